//! The daemon's write-ahead log: one line per gallery change,
//! `<crc32 hex> <json>\n`, appended and fsynced before a write is
//! acknowledged. On start the log is replayed onto the gallery file. A torn
//! tail (a crash mid-append leaves a last line without its newline) is cut
//! off and reported: that write was never acknowledged. A complete line
//! that fails its checksum or does not parse is skipped and reported, and
//! replay goes on: one bad record never hides the acknowledged ones after
//! it (#14). What is logged is checked at the request ([`crate::gallery::Entry::check_limits`]),
//! so every record this build writes, it reads back. Compaction saves the
//! gallery atomically, then empties the log.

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
    /// Bytes of torn tail dropped (0 when the log ended cleanly).
    pub dropped_bytes: u64,
    /// Why the tail was dropped.
    pub damage: Option<String>,
    /// Complete records that were skipped (bad checksum, unreadable), each
    /// with its place and reason.
    pub skipped: Vec<String>,
}

fn encode(op: &Op) -> Result<String> {
    let json = serde_json::to_string(op).map_err(|e| Error::invalid("wal", e.to_string()))?;
    Ok(format!("{:08x} {json}\n", crc32fast::hash(json.as_bytes())))
}

/// One complete line (without its newline) as an op, or why not.
fn decode(line: &[u8]) -> std::result::Result<Op, String> {
    let text = std::str::from_utf8(line).map_err(|_| "not UTF-8".to_string())?;
    let (crc, json) = text
        .split_once(' ')
        .ok_or_else(|| "no checksum".to_string())?;
    if u32::from_str_radix(crc, 16).ok() != Some(crc32fast::hash(json.as_bytes())) {
        return Err("checksum mismatch".into());
    }
    serde_json::from_str::<Op>(json).map_err(|e| format!("bad record: {e}"))
}

/// Reads `path` (missing = empty) and returns its good records; truncates a
/// torn last line so later appends follow good data.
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
        let at = good;
        let bad = |why: &str| format!("record {n} (byte {at}): {why}");
        if line.last() != Some(&b'\n') {
            out.damage = Some(bad("torn (no newline)"));
            break;
        }
        good += read as u64;
        match decode(&line[..line.len() - 1]) {
            Ok(op) => out.ops.push(op),
            Err(why) => out.skipped.push(bad(&why)),
        }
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
        // A flipped byte inside record 3 loses record 3 only (#14).
        let r = replay(&p).unwrap();
        assert_eq!(r.ops, [0, 1, 3, 4].map(op).to_vec());
        assert_eq!(r.skipped.len(), 1, "{:?}", r.skipped);
        assert!(r.skipped[0].contains("record 3") && r.skipped[0].contains("checksum"));
        assert!(r.damage.is_none());
    }
}
