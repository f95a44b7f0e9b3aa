//! The gallery file: `STAGGALL` magic, u16 version, u16 minimum readable
//! version, then length-prefixed records (`kind u8`, `len u32 LE`, bytes):
//! kind 1 the code sizes (JSON), kind 2 one entry (JSON, v1 files), kind 3
//! one entry in binary (v2, written since #16: a 1M-entry gallery is 0.5 GB
//! instead of 1.3 GB of JSON floats and loads in seconds; layout at
//! [`encode_entry`]), kind 4 the encoder the codes came from (JSON of
//! [`Provenance`], v3, written when the gallery knows it; a v2 reader skips
//! it as an unknown kind, so v3 files stay readable by v2 builds), kind 0xFF
//! the end (CRC-32 of every byte before it, u64 entry count). Both entry
//! kinds are read. Unknown kinds are
//! skipped, so later versions can add records; a missing end record, a CRC
//! mismatch, a truncated record or bytes after the end record is a clear
//! error. An entry record that is intact (the CRC holds) but that this build
//! will not take (over the entry limits, bad JSON from another writer) is
//! skipped with a warning: one entry never makes the file unreadable (#14);
//! so is a provenance record this build cannot read (the gallery then
//! counts as one that records none).
//! Written atomically (temp file, fsync, rename).

use std::io::Write;
use std::path::Path;

use super::{BulkLoad, Dims, Entry, Gallery, Provenance};
use crate::error::Location;
use crate::model::Codes;
use crate::{Error, Result};

/// The first bytes of every gallery file.
pub const MAGIC: &[u8; 8] = b"STAGGALL";
const VERSION: u16 = 3;
/// Files hold binary entries (kind 3), which a v1 reader would skip as an
/// unknown kind and then miscount: it must refuse them by version instead.
/// v3 only adds the provenance record, which v2 readers skip.
const MIN_READABLE: u16 = 2;
const MAX_RECORD: usize = 16 << 20;
const KIND_DIMS: u8 = 1;
const KIND_ENTRY_JSON: u8 = 2;
const KIND_ENTRY: u8 = 3;
const KIND_PROVENANCE: u8 = 4;
const KIND_END: u8 = 0xFF;

/// Writes records, hashing every byte for the end record.
struct RecordWriter<'a> {
    out: &'a mut dyn Write,
    crc: crc32fast::Hasher,
}

impl RecordWriter<'_> {
    fn raw(&mut self, b: &[u8]) -> std::io::Result<()> {
        self.crc.update(b);
        self.out.write_all(b)
    }

    fn record(&mut self, kind: u8, bytes: &[u8]) -> std::io::Result<()> {
        self.raw(&[kind])?;
        self.raw(&(bytes.len() as u32).to_le_bytes())?;
        self.raw(bytes)
    }
}

fn put_str(out: &mut Vec<u8>, s: &str) {
    out.extend((s.len() as u32).to_le_bytes());
    out.extend_from_slice(s.as_bytes());
}

fn put_floats(out: &mut Vec<u8>, v: &[f32]) {
    for x in v {
        out.extend(x.to_le_bytes());
    }
}

/// One entry as a binary record body: `id`, `label`, `source` and the
/// metadata's JSON text (empty for null) each as `u32 LE length + UTF-8`;
/// then `r` (4 × f32 LE), `x`, `z_r`, `z_e`, `z_i` (f32 LE, as many as the
/// dims record says), a flag byte (1: log σ² follow), and `logvar_r`,
/// `logvar_e`, `logvar_i` when flagged. Floats round-trip bit for bit.
pub fn encode_entry(e: &Entry, out: &mut Vec<u8>) {
    out.clear();
    put_str(out, &e.id);
    put_str(out, &e.label);
    put_str(out, &e.source);
    let meta = if e.metadata.is_null() {
        String::new()
    } else {
        e.metadata.to_string()
    };
    put_str(out, &meta);
    let c = &e.codes;
    put_floats(out, &c.r);
    for v in [&c.x, &c.z_r, &c.z_e, &c.z_i] {
        put_floats(out, v);
    }
    let has_logvar = !(c.logvar_r.is_empty() && c.logvar_e.is_empty() && c.logvar_i.is_empty());
    out.push(u8::from(has_logvar));
    if has_logvar {
        for v in [&c.logvar_r, &c.logvar_e, &c.logvar_i] {
            put_floats(out, v);
        }
    }
}

/// A cursor over one record body.
struct Fields<'a> {
    b: &'a [u8],
    pos: usize,
}

impl<'a> Fields<'a> {
    fn take(&mut self, n: usize, what: &str) -> std::result::Result<&'a [u8], String> {
        let end = self
            .pos
            .checked_add(n)
            .filter(|&e| e <= self.b.len())
            .ok_or_else(|| format!("entry record ends inside {what}"))?;
        let s = &self.b[self.pos..end];
        self.pos = end;
        Ok(s)
    }

    fn string(&mut self, what: &str) -> std::result::Result<String, String> {
        let n = self.take(4, what)?;
        let n = u32::from_le_bytes([n[0], n[1], n[2], n[3]]) as usize;
        let s = self.take(n, what)?;
        String::from_utf8(s.to_vec()).map_err(|_| format!("{what} is not UTF-8"))
    }

    fn floats(&mut self, n: usize, what: &str) -> std::result::Result<Vec<f32>, String> {
        let bytes = self.take(n.saturating_mul(4), what)?;
        Ok(bytes
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect())
    }
}

/// Reads [`encode_entry`]'s layout; the message says what is wrong.
fn decode_entry(d: Dims, b: &[u8]) -> std::result::Result<Entry, String> {
    let mut f = Fields { b, pos: 0 };
    let id = f.string("id")?;
    let label = f.string("label")?;
    let source = f.string("source")?;
    let meta = f.string("metadata")?;
    let metadata = if meta.is_empty() {
        serde_json::Value::Null
    } else {
        serde_json::from_str(&meta).map_err(|e| format!("metadata: {e}"))?
    };
    let r = f.floats(4, "r")?;
    let x = f.floats(d.x, "x")?;
    let z_r = f.floats(d.z_r, "z_r")?;
    let z_e = f.floats(d.z_e, "z_e")?;
    let z_i = f.floats(d.z_i, "z_i")?;
    let (logvar_r, logvar_e, logvar_i) = match f.take(1, "the log σ² flag")?[0] {
        0 => Default::default(),
        1 => (
            f.floats(d.z_r, "logvar_r")?,
            f.floats(d.z_e, "logvar_e")?,
            f.floats(d.z_i, "logvar_i")?,
        ),
        flag => return Err(format!("log σ² flag {flag} (expected 0 or 1)")),
    };
    if f.pos != b.len() {
        return Err(format!(
            "{} bytes after the entry's last field",
            b.len() - f.pos
        ));
    }
    Ok(Entry {
        id,
        label,
        metadata,
        source,
        codes: Codes {
            r: [r[0], r[1], r[2], r[3]],
            x,
            z_r,
            z_e,
            z_i,
            logvar_r,
            logvar_e,
            logvar_i,
        },
    })
}

/// Streams a gallery in the current format.
///
/// # Errors
/// What `out` returns.
pub fn write_to(g: &Gallery, out: &mut dyn Write) -> std::io::Result<()> {
    let mut w = RecordWriter {
        out,
        crc: crc32fast::Hasher::new(),
    };
    w.raw(MAGIC)?;
    w.raw(&VERSION.to_le_bytes())?;
    w.raw(&MIN_READABLE.to_le_bytes())?;
    w.record(
        KIND_DIMS,
        &serde_json::to_vec(&g.dims()).unwrap_or_default(),
    )?;
    if let Some(p) = g.provenance() {
        w.record(KIND_PROVENANCE, &serde_json::to_vec(p).unwrap_or_default())?;
    }
    let mut body = Vec::new();
    for e in g.entries() {
        encode_entry(e, &mut body);
        w.record(KIND_ENTRY, &body)?;
    }
    let crc = w.crc.clone().finalize();
    let mut end = Vec::with_capacity(12);
    end.extend(crc.to_le_bytes());
    end.extend((g.len() as u64).to_le_bytes());
    w.record(KIND_END, &end)
}

/// Serialises a gallery.
pub fn to_bytes(g: &Gallery) -> Vec<u8> {
    let mut out = Vec::new();
    // Writing to a Vec cannot fail.
    let _ = write_to(g, &mut out);
    out
}

/// Writes a gallery atomically (streamed: memory stays flat).
///
/// # Errors
/// [`Error::Io`] naming the file.
pub fn save(g: &Gallery, path: &Path) -> Result<()> {
    crate::cloud::write_atomically(path, |w| {
        let mut buf = std::io::BufWriter::with_capacity(1 << 20, w);
        write_to(g, &mut buf)?;
        buf.flush()
    })
}

/// Parses gallery bytes; `path` names the source in errors.
///
/// # Errors
/// [`Error::Parse`] with the byte offset of the problem, or
/// [`Error::UnsupportedFormat`] for a file newer than this build reads.
pub fn from_bytes(path: &Path, b: &[u8]) -> Result<Gallery> {
    parse(path, b).map(BulkLoad::finish)
}

/// The entries of a gallery file, checked, not yet indexed.
fn parse(path: &Path, b: &[u8]) -> Result<BulkLoad> {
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
    let mut gallery: Option<BulkLoad> = None;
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
                // Indexed once at the end.
                gallery = Some(BulkLoad::new(d));
            }
            KIND_PROVENANCE => {
                let g = gallery
                    .as_mut()
                    .ok_or_else(|| perr(pos, "provenance before the dims record".into()))?;
                match serde_json::from_slice::<Provenance>(body) {
                    Ok(p) => g.set_provenance(Some(p)),
                    Err(why) => {
                        tracing::warn!(gallery = %path.display(), byte = pos, %why, "skipping a provenance record this build does not read");
                    }
                }
            }
            KIND_ENTRY | KIND_ENTRY_JSON => {
                let g = gallery
                    .as_mut()
                    .ok_or_else(|| perr(pos, "entry before the dims record".into()))?;
                let parsed = if kind == KIND_ENTRY {
                    decode_entry(g.dims(), body)
                } else {
                    serde_json::from_slice::<Entry>(body).map_err(|e| e.to_string())
                };
                let added = parsed.and_then(|e| g.push(e).map_err(|e| e.to_string()));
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
    let entries = parse(path, &b)?;
    // The file's bytes go before the indexes are built: 1.25 GB at 1M.
    drop(b);
    Ok(entries.finish())
}
