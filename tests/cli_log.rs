//! The binary's log filter (`--log`, `RUST_LOG`): the `level` and
//! `target=level` directives users write select what reaches stderr, a bad
//! `--log` is a usage error, a bad `RUST_LOG` is reported and ignored. The
//! event watched is `preprocess`'s `info` summary
//! (target `scantag::cli::preprocess`).

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a panic is the failure report

use std::process::{Command, Output};

const EVENT: &str = "preprocess done";

fn preprocess(log: Option<&str>, rust_log: Option<&str>) -> Output {
    let d = tempfile::tempdir().unwrap();
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_scantag"));
    cmd.env_remove("RUST_LOG").env("NO_COLOR", "1");
    if let Some(v) = rust_log {
        cmd.env("RUST_LOG", v);
    }
    if let Some(v) = log {
        cmd.args(["--log", v]);
    }
    cmd.arg("preprocess")
        .arg(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/tests/data/anny_template.obj"
        ))
        .arg(d.path().join("out.ply"))
        .args(["--sample-surface", "300"]);
    cmd.output().unwrap()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn the_log_filter_selects_levels_and_targets() {
    let cases: [(Option<&str>, Option<&str>, bool); 7] = [
        (None, None, false),                                      // default: warn
        (Some("info"), None, true),                               // a level
        (Some("warn,scantag::cli::preprocess=info"), None, true), // a target's own level
        (Some("warn,scantag::cli=info"), None, true),             // a parent module
        (Some("info,scantag::cli=warn"), None, false),            // the more specific one wins
        (None, Some("scantag=info"), true),                       // RUST_LOG
        (Some("warn"), Some("info"), false),                      // --log overrides RUST_LOG
    ];
    for (log, rust_log, shown) in cases {
        let o = preprocess(log, rust_log);
        assert!(o.status.success(), "{log:?} {rust_log:?}: {}", stderr(&o));
        assert_eq!(
            stderr(&o).contains(EVENT),
            shown,
            "--log {log:?}, RUST_LOG {rust_log:?}: {}",
            stderr(&o)
        );
    }
}

#[test]
fn a_bad_log_flag_is_a_usage_error_and_a_bad_rust_log_is_ignored() {
    let o = preprocess(Some("scantag=loud"), None);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("bad log filter \"scantag=loud\""),
        "{}",
        stderr(&o)
    );

    let o = preprocess(None, Some("scantag=loud"));
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("ignoring RUST_LOG=\"scantag=loud\""),
        "{}",
        stderr(&o)
    );
    assert!(
        !stderr(&o).contains(EVENT),
        "falls back to warn: {}",
        stderr(&o)
    );
}
