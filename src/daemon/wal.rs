//! The daemon's write-ahead log: one line per gallery change,
//! `<crc32 hex> <json>\n`, appended and fsynced before a write is
//! acknowledged. On start the log is replayed onto the gallery file; a torn
//! or corrupt tail (a crash mid-append) is cut off at the last good record
//! and reported. Compaction saves the gallery atomically, then empties the log.

use std::fs::{File, OpenOptions};
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::gallery::Entry;
use crate::{Error, Result};

/// One logged change.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "op", rename_all = "lowercase")]
pub enum Op {
    /// An entry was added.
    Add {
        /// The entry.
        entry: Box<Entry>,
    },
    /// An entry was removed.
    Remove {
        /// Its id.
        id: String,
    },
}

/// An open log, appending.
#[derive(Debug)]
pub struct Wal {
    path: PathBuf,
    file: File,
    records: usize,
}

/// What replay found.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Replay {
    /// Good records, in order.
    pub ops: Vec<Op>,
    /// Bytes of torn/corrupt tail dropped (0 when the log was clean).
    pub dropped_bytes: u64,
    /// Why the tail was dropped.
    pub damage: Option<String>,
}

fn encode(op: &Op) -> Result<String> {
    let json = serde_json::to_string(op).map_err(|e| Error::invalid("wal", e.to_string()))?;
    Ok(format!("{:08x} {json}\n", crc32fast::hash(json.as_bytes())))
}

/// Reads `path` (missing = empty) and returns its good prefix; truncates the
/// file to that prefix so later appends follow good data.
///
/// # Errors
/// [`Error::Io`] when the file cannot be read or truncated.
pub fn replay(path: &Path) -> Result<Replay> {
    let file = match File::open(path) {
        Ok(f) => f,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Replay::default()),
        Err(e) => return Err(Error::io(path, e)),
    };
    let total = file.metadata().map_err(|e| Error::io(path, e))?.len();
    let mut reader = BufReader::new(file);
    let mut out = Replay::default();
    let mut good = 0u64;
    let mut line = Vec::new();
    let mut n = 0usize;
    loop {
        line.clear();
        let read = reader
            .read_until(b'\n', &mut line)
            .map_err(|e| Error::io(path, e))?;
        if read == 0 {
            break;
        }
        n += 1;
        let bad = |why: &str| format!("record {n} (byte {good}): {why}");
        if line.last() != Some(&b'\n') {
            out.damage = Some(bad("torn (no newline)"));
            break;
        }
        let text = match std::str::from_utf8(&line[..line.len() - 1]) {
            Ok(t) => t,
            Err(_) => {
                out.damage = Some(bad("not UTF-8"));
                break;
            }
        };
        let Some((crc, json)) = text.split_once(' ') else {
            out.damage = Some(bad("no checksum"));
            break;
        };
        if u32::from_str_radix(crc, 16).ok() != Some(crc32fast::hash(json.as_bytes())) {
            out.damage = Some(bad("checksum mismatch"));
            break;
        }
        match serde_json::from_str::<Op>(json) {
            Ok(op) => out.ops.push(op),
            Err(e) => {
                out.damage = Some(bad(&format!("bad record: {e}")));
                break;
            }
        }
        good += read as u64;
    }
    out.dropped_bytes = total - good;
    if out.dropped_bytes > 0 {
        let f = OpenOptions::new()
            .write(true)
            .open(path)
            .map_err(|e| Error::io(path, e))?;
        f.set_len(good).map_err(|e| Error::io(path, e))?;
        f.sync_all().map_err(|e| Error::io(path, e))?;
    }
    Ok(out)
}

impl Wal {
    /// Opens (creating) the log for appending; `records` already in it.
    ///
    /// # Errors
    /// [`Error::Io`].
    pub fn open(path: &Path, records: usize) -> Result<Wal> {
        let file = OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)
            .map_err(|e| Error::io(path, e))?;
        Ok(Wal {
            path: path.to_path_buf(),
            file,
            records,
        })
    }

    /// Appends one record and waits until it is on disk.
    ///
    /// # Errors
    /// [`Error::Io`]; the change must then not be acknowledged.
    pub fn append(&mut self, op: &Op) -> Result<()> {
        let line = encode(op)?;
        self.file
            .write_all(line.as_bytes())
            .and_then(|_| self.file.sync_data())
            .map_err(|e| Error::io(&self.path, e))?;
        self.records += 1;
        Ok(())
    }

    /// Records since the last compaction.
    pub fn records(&self) -> usize {
        self.records
    }

    /// Empties the log (after the gallery file holds every change).
    ///
    /// # Errors
    /// [`Error::Io`].
    pub fn clear(&mut self) -> Result<()> {
        self.file
            .set_len(0)
            .and_then(|_| self.file.sync_all())
            .map_err(|e| Error::io(&self.path, e))?;
        self.records = 0;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn op(i: usize) -> Op {
        Op::Remove {
            id: format!("e{i}"),
        }
    }

    #[test]
    fn round_trip_and_torn_tail() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("g.wal");
        let mut w = Wal::open(&p, 0).unwrap();
        for i in 0..5 {
            w.append(&op(i)).unwrap();
        }
        drop(w);
        assert_eq!(replay(&p).unwrap().ops, (0..5).map(op).collect::<Vec<_>>());
        // A crash mid-append: half a record at the end.
        let mut bytes = std::fs::read(&p).unwrap();
        let good = bytes.len();
        bytes.extend_from_slice(b"deadbeef {\"op\":\"remo");
        std::fs::write(&p, &bytes).unwrap();
        let r = replay(&p).unwrap();
        assert_eq!(r.ops.len(), 5);
        assert!(r.damage.unwrap().contains("record 6"));
        assert_eq!(std::fs::metadata(&p).unwrap().len() as usize, good);
        // A flipped byte inside record 3 keeps records 1-2 only.
        let mut bytes = std::fs::read(&p).unwrap();
        let third = bytes
            .iter()
            .enumerate()
            .filter(|(_, &b)| b == b'\n')
            .nth(1)
            .unwrap()
            .0
            + 12;
        bytes[third] ^= 0x20;
        std::fs::write(&p, &bytes).unwrap();
        let r = replay(&p).unwrap();
        assert_eq!(r.ops.len(), 2);
        assert!(r.damage.unwrap().contains("checksum"));
    }
}
