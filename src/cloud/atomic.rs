//! Atomic writes of durable files: write a temporary sibling, fsync it,
//! rename it over the target, fsync the directory. A crash leaves either
//! the old file or the new one, never a torn one. The sibling is made by
//! `tempfile` (`O_EXCL`, a random name: no symlink is followed and two
//! threads never share it, #14); it is named `.NAME.tmp*` so a sibling left
//! by a killed process is recognisable.

use std::io::Write;
use std::path::Path;

use crate::{Error, Result};

/// Writes the bytes produced by `fill` to `path` atomically.
///
/// # Errors
/// [`Error::Io`] naming `path` when any step fails; the temporary file is
/// removed on failure.
pub fn write_atomically(
    path: &Path,
    fill: impl FnOnce(&mut dyn Write) -> std::io::Result<()>,
) -> Result<()> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => std::path::PathBuf::from("."),
    };
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "out".into());
    let result = (|| -> std::io::Result<()> {
        let tmp = tempfile::Builder::new()
            .prefix(&format!(".{name}.tmp"))
            .tempfile_in(&dir)?;
        let mut w = std::io::BufWriter::new(tmp);
        fill(&mut w)?;
        let tmp = w.into_inner().map_err(|e| e.into_error())?;
        tmp.as_file().sync_all()?;
        // On failure the temporary file is removed when dropped.
        tmp.persist(path).map_err(|e| e.error)?;
        // Persist the rename itself; not all platforms allow opening a dir.
        if let Ok(d) = std::fs::File::open(&dir) {
            let _ = d.sync_all();
        }
        Ok(())
    })();
    result.map_err(|e| Error::io(path, e))?;
    Ok(())
}
