//! The gallery file: `STAGGALL` magic, u16 version, u16 minimum readable
//! version, then length-prefixed records (`kind u8`, `len u32 LE`, bytes):
//! kind 1 the code sizes (JSON), kind 2 one entry (JSON), kind 0xFF the end
//! (CRC-32 of every byte before it, u64 entry count). Unknown kinds are
//! skipped, so later versions can add records; a missing end record, a CRC
//! mismatch, a truncated record or bytes after the end record is a clear
//! error. An entry record that is intact (the CRC holds) but that this build
//! will not take (over the entry limits, bad JSON from another writer) is
//! skipped with a warning: one entry never makes the file unreadable (#14).
//! Written atomically (temp file, fsync, rename).

use std::path::Path;

use super::{Dims, Entry, Gallery};
use crate::error::Location;
use crate::{Error, Result};

const MAGIC: &[u8; 8] = b"STAGGALL";
const VERSION: u16 = 1;
const MIN_READABLE: u16 = 1;
const MAX_RECORD: usize = 16 << 20;
const KIND_DIMS: u8 = 1;
const KIND_ENTRY: u8 = 2;
const KIND_END: u8 = 0xFF;

fn record(out: &mut Vec<u8>, kind: u8, bytes: &[u8]) {
    out.push(kind);
    out.extend((bytes.len() as u32).to_le_bytes());
    out.extend_from_slice(bytes);
}

/// Serialises a gallery.
pub fn to_bytes(g: &Gallery) -> Vec<u8> {
    let mut out = Vec::new();
    out.extend_from_slice(MAGIC);
    out.extend(VERSION.to_le_bytes());
    out.extend(MIN_READABLE.to_le_bytes());
    record(
        &mut out,
        KIND_DIMS,
        &serde_json::to_vec(&g.dims()).unwrap_or_default(),
    );
    for e in g.entries() {
        record(
            &mut out,
            KIND_ENTRY,
            &serde_json::to_vec(e).unwrap_or_default(),
        );
    }
    let crc = crc32fast::hash(&out);
    let mut end = Vec::with_capacity(12);
    end.extend(crc.to_le_bytes());
    end.extend((g.len() as u64).to_le_bytes());
    record(&mut out, KIND_END, &end);
    out
}

/// Writes a gallery atomically.
///
/// # Errors
/// [`Error::Io`] naming the file.
pub fn save(g: &Gallery, path: &Path) -> Result<()> {
    let bytes = to_bytes(g);
    crate::cloud::write_atomically(path, |w| w.write_all(&bytes))
}

/// Parses gallery bytes; `path` names the source in errors.
///
/// # Errors
/// [`Error::Parse`] with the byte offset of the problem, or
/// [`Error::UnsupportedFormat`] for a file newer than this build reads.
pub fn from_bytes(path: &Path, b: &[u8]) -> Result<Gallery> {
    let perr = |off: usize, m: String| Error::parse(path, Location::Byte(off as u64), m);
    if b.len() < 12 || &b[..8] != MAGIC {
        return Err(perr(0, "not a scantag gallery (bad magic)".into()));
    }
    let version = u16::from_le_bytes([b[8], b[9]]);
    let min = u16::from_le_bytes([b[10], b[11]]);
    if min > VERSION {
        return Err(Error::UnsupportedFormat {
            path: path.into(),
            message: format!(
                "gallery v{version} needs a reader of v{min}; this build reads v{VERSION}"
            ),
        });
    }
    let mut pos = 12;
    let mut gallery: Option<Gallery> = None;
    let mut skipped = 0u64;
    loop {
        if pos + 5 > b.len() {
            return Err(perr(
                pos,
                "file ends without its end record (truncated?)".into(),
            ));
        }
        let kind = b[pos];
        let len = u32::from_le_bytes([b[pos + 1], b[pos + 2], b[pos + 3], b[pos + 4]]) as usize;
        if len > MAX_RECORD || pos + 5 + len > b.len() {
            return Err(perr(
                pos,
                format!("record of {len} bytes runs past the end (truncated?)"),
            ));
        }
        let body = &b[pos + 5..pos + 5 + len];
        match kind {
            KIND_DIMS => {
                let d: Dims = serde_json::from_slice(body)
                    .map_err(|e| perr(pos, format!("dims record: {e}")))?;
                gallery = Some(Gallery::new(d));
            }
            KIND_ENTRY => {
                let g = gallery
                    .as_mut()
                    .ok_or_else(|| perr(pos, "entry before the dims record".into()))?;
                let added = serde_json::from_slice::<Entry>(body)
                    .map_err(|e| e.to_string())
                    .and_then(|e| g.add(e).map_err(|e| e.to_string()));
                if let Err(why) = added {
                    skipped += 1;
                    tracing::warn!(gallery = %path.display(), byte = pos, %why, "skipping an entry record this build does not take");
                }
            }
            KIND_END => {
                if len < 12 {
                    return Err(perr(pos, "short end record".into()));
                }
                let want = u32::from_le_bytes([body[0], body[1], body[2], body[3]]);
                let got = crc32fast::hash(&b[..pos]);
                if want != got {
                    return Err(perr(pos, format!("checksum mismatch (stored {want:#010x}, computed {got:#010x}): the file is damaged")));
                }
                let n = u64::from_le_bytes(body[4..12].try_into().unwrap_or([0; 8]));
                let g = gallery.ok_or_else(|| perr(pos, "no dims record".into()))?;
                if n != g.len() as u64 + skipped {
                    return Err(perr(
                        pos,
                        format!(
                            "end record counts {n} entries, found {}",
                            g.len() as u64 + skipped
                        ),
                    ));
                }
                let after = b.len() - (pos + 5 + len);
                if after > 0 {
                    return Err(perr(
                        pos + 5 + len,
                        format!("{after} bytes after the end record: the file is damaged or was appended to"),
                    ));
                }
                return Ok(g);
            }
            _ => {} // unknown record kinds are skipped
        }
        pos += 5 + len;
    }
}

/// Loads a gallery file.
///
/// # Errors
/// As [`from_bytes`], plus [`Error::Io`].
pub fn load(path: &Path) -> Result<Gallery> {
    let b = crate::cloud::io::read_input(path, crate::cloud::io::MAX_INPUT_BYTES)?;
    from_bytes(path, &b)
}
