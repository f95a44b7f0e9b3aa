//! Progress bars for long training work (hidden when not asked for).

use indicatif::{ProgressBar, ProgressStyle};

/// A bar of `len` steps labelled `msg`, or a hidden one.
pub fn bar(len: u64, msg: &str, visible: bool) -> ProgressBar {
    let b = if visible {
        ProgressBar::new(len)
    } else {
        ProgressBar::hidden()
    };
    b.set_style(
        ProgressStyle::with_template("{msg} [{bar:30}] {pos}/{len} {per_sec} eta {eta}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    b.set_message(msg.to_string());
    b
}
