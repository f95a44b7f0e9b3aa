//! A bounded, CRC-checked walk over the data section of an MCAP file, the
//! one read path of [`super::reader`] (replay, inspect, sensor metadata).
//!
//! Written here over the `mcap` crate's record parser rather than its
//! `MessageStream` (#14): that stream reserves whatever length a record
//! header claims (one flipped bit in a recording aborted the process with a
//! 2.9 EB allocation) and checks no chunk CRC by default (five single-bit
//! flips replayed silently as different depth images). Here:
//!
//! - every length is checked against the bytes that are really there before
//!   anything is sliced or reserved; a chunk may not claim more than
//!   [`MAX_CHUNK_BYTES`] uncompressed, and zstd output is bounded by the
//!   claimed size;
//! - a chunk is decompressed whole and its CRC checked *before* any of its
//!   messages is handed on, so a damaged chunk yields nothing and is
//!   reported as [`Damage`]; reading goes on with the next chunk, whose
//!   framing (the outer record length) is intact;
//! - a damaged outer record length (or a truncated file) ends the walk
//!   there: everything before it has been read, and the stop is reported.
//!
//! Messages outside chunks (unchunked writers) are read too; they carry no
//! CRC in the format.
//!
//! The five record kinds we read (Schema, Channel, Message, Chunk,
//! Metadata) are decoded here too, by a bounds-checked field reader: the
//! `mcap` crate's
//! `parse_record` reserves a string's claimed length before checking it is
//! there (a flipped length byte asked for 1 GiB; found by
//! tests/fuzz_parsers.rs under a memory cap).

use std::borrow::Cow;
use std::collections::{BTreeMap, HashMap};
use std::ops::ControlFlow;
use std::sync::Arc;

use mcap::records::op;

/// Largest uncompressed chunk accepted (our writer makes 4 MiB chunks).
pub const MAX_CHUNK_BYTES: u64 = 128 << 20;

/// Skipped records listed in a [`ScanReport`] (the rest are only counted:
/// a crafted file of tiny bad records must not grow the report unbounded).
pub const MAX_LISTED_DAMAGE: usize = 16;

/// A channel as declared in the file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChannelMeta {
    /// Topic.
    pub topic: String,
    /// Name of its schema (empty when it has none).
    pub schema: String,
}

/// One message of the file, with its channel.
#[derive(Debug)]
pub struct Message<'a> {
    /// The channel it was logged on.
    pub channel: Arc<ChannelMeta>,
    /// The writer's per-channel sequence number.
    pub sequence: u32,
    /// Log time, ns.
    pub log_time: u64,
    /// The payload.
    pub data: Cow<'a, [u8]>,
}

/// What the walk hands to its visitor, in file order.
#[derive(Debug)]
pub enum Event<'a> {
    /// A metadata record (name and string map).
    Metadata(mcap::records::Metadata),
    /// A message.
    Message(Message<'a>),
}

/// A part of the file that could not be read.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Damage {
    /// Byte offset of the record.
    pub offset: u64,
    /// What is wrong with it.
    pub what: String,
}

impl std::fmt::Display for Damage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "byte {}: {}", self.offset, self.what)
    }
}

/// How the walk ended.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ScanReport {
    /// The first [`MAX_LISTED_DAMAGE`] chunks or records skipped (the walk
    /// went on after each).
    pub skipped: Vec<Damage>,
    /// How many were skipped in all.
    pub skipped_count: u64,
    /// Where and why the walk stopped before the end of the data section
    /// (`None`: it read to the data end, or the visitor stopped it).
    pub stopped: Option<Damage>,
    /// Whether the file ends with a footer and its closing magic.
    pub finished: bool,
    /// Messages handed to the visitor.
    pub messages: u64,
}

impl ScanReport {
    /// One line saying what was lost, or `None` when nothing was.
    pub fn damage(&self) -> Option<String> {
        let mut parts: Vec<String> = Vec::new();
        if let Some(first) = self.skipped.first() {
            parts.push(format!(
                "{} damaged record(s) skipped (first at {first})",
                self.skipped_count
            ));
        }
        if let Some(s) = &self.stopped {
            parts.push(format!("stopped after {} messages at {s}", self.messages));
        }
        (!parts.is_empty()).then(|| parts.join("; "))
    }
}

/// A bounds-checked little-endian reader over one record body.
struct Fields<'a> {
    b: &'a [u8],
}

impl<'a> Fields<'a> {
    fn take(&mut self, n: usize, what: &str) -> Result<&'a [u8], String> {
        if n > self.b.len() {
            return Err(format!(
                "{what}: {n} bytes claimed, {} left in the record",
                self.b.len()
            ));
        }
        let (head, rest) = self.b.split_at(n);
        self.b = rest;
        Ok(head)
    }
    fn u16(&mut self, what: &str) -> Result<u16, String> {
        let b = self.take(2, what)?;
        Ok(u16::from_le_bytes([b[0], b[1]]))
    }
    fn u32(&mut self, what: &str) -> Result<u32, String> {
        let b = self.take(4, what)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }
    fn u64(&mut self, what: &str) -> Result<u64, String> {
        let mut a = [0u8; 8];
        a.copy_from_slice(self.take(8, what)?);
        Ok(u64::from_le_bytes(a))
    }
    /// `u32` length + bytes.
    fn bytes32(&mut self, what: &str) -> Result<&'a [u8], String> {
        let n = self.u32(what)? as usize;
        self.take(n, what)
    }
    fn string(&mut self, what: &str) -> Result<String, String> {
        let b = self.bytes32(what)?;
        String::from_utf8(b.to_vec()).map_err(|_| format!("{what}: not UTF-8"))
    }
    /// `u32` byte length, then key/value string pairs.
    fn map(&mut self, what: &str) -> Result<BTreeMap<String, String>, String> {
        let mut inner = Fields {
            b: self.bytes32(what)?,
        };
        let mut out = BTreeMap::new();
        while !inner.b.is_empty() {
            let k = inner.string(what)?;
            let v = inner.string(what)?;
            out.insert(k, v);
        }
        Ok(out)
    }
    fn rest(self) -> &'a [u8] {
        self.b
    }
}

/// The records the walk uses, decoded by [`decode`].
enum Record<'a> {
    Schema {
        id: u16,
        name: String,
    },
    Channel {
        id: u16,
        schema_id: u16,
        topic: String,
    },
    Message(Message<'a>),
    Chunk(ChunkHeader<'a>),
    Metadata(mcap::records::Metadata),
    Other,
}

struct ChunkHeader<'a> {
    uncompressed_size: u64,
    uncompressed_crc: u32,
    compression: String,
    data: &'a [u8],
}

/// Decodes a record body (MCAP spec, "Records"); message channels are
/// linked by the caller, so `Message.channel` is filled in there.
fn decode<'a>(opcode: u8, body: &'a [u8], links: &Links) -> Result<Record<'a>, String> {
    let mut f = Fields { b: body };
    Ok(match opcode {
        op::SCHEMA => {
            let id = f.u16("schema id")?;
            let name = f.string("schema name")?;
            f.string("schema encoding")?;
            f.bytes32("schema data")?;
            Record::Schema { id, name }
        }
        op::CHANNEL => {
            let id = f.u16("channel id")?;
            let schema_id = f.u16("channel schema id")?;
            let topic = f.string("channel topic")?;
            f.string("channel message encoding")?;
            f.map("channel metadata")?;
            Record::Channel {
                id,
                schema_id,
                topic,
            }
        }
        op::MESSAGE => {
            let channel_id = f.u16("message channel id")?;
            let sequence = f.u32("message sequence")?;
            let log_time = f.u64("message log time")?;
            f.u64("message publish time")?;
            let channel = links
                .channels
                .get(&channel_id)
                .cloned()
                .ok_or_else(|| format!("message on undeclared channel {channel_id}"))?;
            Record::Message(Message {
                channel,
                sequence,
                log_time,
                data: Cow::Borrowed(f.rest()),
            })
        }
        op::CHUNK => {
            f.u64("chunk start time")?;
            f.u64("chunk end time")?;
            let uncompressed_size = f.u64("chunk uncompressed size")?;
            let uncompressed_crc = f.u32("chunk CRC")?;
            let compression = f.string("chunk compression")?;
            let n = f.u64("chunk compressed size")?;
            let data = f.take(usize::try_from(n).unwrap_or(usize::MAX), "chunk records")?;
            Record::Chunk(ChunkHeader {
                uncompressed_size,
                uncompressed_crc,
                compression,
                data,
            })
        }
        op::METADATA => {
            let name = f.string("metadata name")?;
            let metadata = f.map("metadata map")?;
            Record::Metadata(mcap::records::Metadata { name, metadata })
        }
        _ => Record::Other,
    })
}

#[derive(Default)]
struct Links {
    schemas: HashMap<u16, String>,
    channels: HashMap<u16, Arc<ChannelMeta>>,
}

/// One framed record: `(opcode, body, offset of the next record)`, or why
/// the framing at `pos` is broken.
fn frame(bytes: &[u8], pos: usize) -> Result<(u8, &[u8], usize), String> {
    let rest = bytes.len() - pos;
    if rest < 9 {
        return Err(format!(
            "{rest} bytes left, a record header needs 9 (truncated?)"
        ));
    }
    let opcode = bytes[pos];
    let mut len = [0u8; 8];
    len.copy_from_slice(&bytes[pos + 1..pos + 9]);
    let len = u64::from_le_bytes(len);
    if len > (rest - 9) as u64 {
        return Err(format!(
            "record 0x{opcode:02x} claims {len} bytes, {} remain (truncated or damaged)",
            rest - 9
        ));
    }
    let end = pos + 9 + len as usize;
    Ok((opcode, &bytes[pos + 9..end], end))
}

fn decompress<'a>(compression: &str, data: &'a [u8], size: u64) -> Result<Cow<'a, [u8]>, String> {
    if size > MAX_CHUNK_BYTES {
        return Err(format!(
            "chunk claims {size} bytes uncompressed, more than the {MAX_CHUNK_BYTES} accepted"
        ));
    }
    let out: Cow<'a, [u8]> = match compression {
        "" => Cow::Borrowed(data),
        "zstd" => Cow::Owned(
            zstd::bulk::decompress(data, size as usize).map_err(|e| format!("zstd: {e}"))?,
        ),
        other => return Err(format!("chunk compression `{other}` is not supported")),
    };
    if out.len() as u64 != size {
        return Err(format!(
            "chunk holds {} bytes, its header says {size}",
            out.len()
        ));
    }
    Ok(out)
}

/// Links and hands on one decoded non-chunk record.
fn visit_record<F>(
    record: Record<'_>,
    links: &mut Links,
    report: &mut ScanReport,
    visit: &mut F,
) -> ControlFlow<()>
where
    F: FnMut(Event<'_>) -> ControlFlow<()>,
{
    match record {
        Record::Schema { id, name } => {
            links.schemas.insert(id, name);
        }
        Record::Channel {
            id,
            schema_id,
            topic,
        } => {
            let schema = links.schemas.get(&schema_id).cloned().unwrap_or_default();
            links
                .channels
                .insert(id, Arc::new(ChannelMeta { topic, schema }));
        }
        Record::Message(m) => {
            report.messages += 1;
            return visit(Event::Message(m));
        }
        Record::Metadata(m) => return visit(Event::Metadata(m)),
        Record::Chunk(_) | Record::Other => {}
    }
    ControlFlow::Continue(())
}

/// Reads one chunk whole, checks it, then hands on its records.
fn visit_chunk<F>(
    header: ChunkHeader<'_>,
    links: &mut Links,
    report: &mut ScanReport,
    visit: &mut F,
) -> Result<ControlFlow<()>, String>
where
    F: FnMut(Event<'_>) -> ControlFlow<()>,
{
    let records = decompress(&header.compression, header.data, header.uncompressed_size)?;
    if header.uncompressed_crc != 0 {
        let crc = crc32fast::hash(&records);
        if crc != header.uncompressed_crc {
            return Err(format!(
                "chunk CRC mismatch (stored {:#010x}, computed {crc:#010x})",
                header.uncompressed_crc
            ));
        }
    }
    let mut pos = 0;
    while pos < records.len() {
        let (opcode, rec, next) =
            frame(&records, pos).map_err(|e| format!("inside the chunk at {pos}: {e}"))?;
        // Messages borrow the decompressed chunk: the visitor sees them
        // while it is alive, nothing is copied per frame.
        let record = match decode(opcode, rec, links)
            .map_err(|e| format!("record 0x{opcode:02x} inside the chunk at {pos}: {e}"))?
        {
            Record::Chunk(_) => return Err(format!("a chunk inside the chunk at {pos}")),
            other => other,
        };
        if visit_record(record, links, report, visit).is_break() {
            return Ok(ControlFlow::Break(()));
        }
        pos = next;
    }
    Ok(ControlFlow::Continue(()))
}

/// Walks the data section of `bytes`, calling `visit` for each metadata
/// record and message until the data end, the footer, the end of the file,
/// broken framing, or `visit` returning `Break`. With `open_chunks` false,
/// chunks are stepped over unread (metadata records sit outside chunks).
/// An event borrows the file or the decompressed chunk it came from, so it
/// lives for the call only.
pub fn scan<F>(bytes: &[u8], open_chunks: bool, mut visit: F) -> ScanReport
where
    F: FnMut(Event<'_>) -> ControlFlow<()>,
{
    let mut report = ScanReport {
        finished: bytes.len() >= 2 * mcap::MAGIC.len() && bytes.ends_with(mcap::MAGIC),
        ..ScanReport::default()
    };
    if !bytes.starts_with(mcap::MAGIC) {
        // A gallery is the file users most often hand here by mistake.
        let what = if bytes.starts_with(crate::gallery::store::MAGIC) {
            "not an MCAP file (bad magic): this is a scantag gallery, see `scantag gallery stats`"
        } else {
            "not an MCAP file (bad magic)"
        };
        report.stopped = Some(Damage {
            offset: 0,
            what: what.into(),
        });
        return report;
    }
    let mut links = Links::default();
    let mut pos = mcap::MAGIC.len();
    while pos < bytes.len() {
        let (opcode, body, next) = match frame(bytes, pos) {
            Ok(f) => f,
            Err(what) => {
                // Closing magic right after the last record of a footer-less
                // file is not damage.
                if &bytes[pos..] != mcap::MAGIC {
                    report.stopped = Some(Damage {
                        offset: pos as u64,
                        what,
                    });
                }
                break;
            }
        };
        let flow = match opcode {
            op::DATA_END | op::FOOTER => break,
            op::CHUNK if !open_chunks => Ok(ControlFlow::Continue(())),
            _ => match decode(opcode, body, &links) {
                Ok(Record::Chunk(h)) => visit_chunk(h, &mut links, &mut report, &mut visit),
                Ok(r) => Ok(visit_record(r, &mut links, &mut report, &mut visit)),
                Err(e) => Err(format!("record 0x{opcode:02x}: {e}")),
            },
        };
        match flow {
            Ok(ControlFlow::Break(())) => break,
            Ok(ControlFlow::Continue(())) => {}
            Err(what) => {
                report.skipped_count += 1;
                if report.skipped.len() < MAX_LISTED_DAMAGE {
                    report.skipped.push(Damage {
                        offset: pos as u64,
                        what,
                    });
                }
            }
        }
        pos = next;
    }
    report
}
