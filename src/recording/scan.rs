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

use std::borrow::Cow;
use std::collections::HashMap;
use std::ops::ControlFlow;
use std::sync::Arc;

use mcap::records::{op, Record};

/// Largest uncompressed chunk accepted (our writer makes 4 MiB chunks).
pub const MAX_CHUNK_BYTES: u64 = 128 << 20;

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
    /// Chunks or records skipped (the walk went on after each).
    pub skipped: Vec<Damage>,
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
        if !self.skipped.is_empty() {
            let first = &self.skipped[0];
            parts.push(format!(
                "{} damaged record(s) skipped (first at {first})",
                self.skipped.len()
            ));
        }
        if let Some(s) = &self.stopped {
            parts.push(format!("stopped after {} messages at {s}", self.messages));
        }
        (!parts.is_empty()).then(|| parts.join("; "))
    }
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

/// Links and hands on one non-chunk record; `Err` for a record that frames
/// but does not parse or refers to an unknown channel.
fn visit_record<'a, F>(
    record: Record<'a>,
    links: &mut Links,
    report: &mut ScanReport,
    visit: &mut F,
) -> Result<ControlFlow<()>, String>
where
    F: FnMut(Event<'a>) -> ControlFlow<()>,
{
    match record {
        Record::Schema { header, .. } => {
            links.schemas.insert(header.id, header.name);
        }
        Record::Channel(c) => {
            let schema = links.schemas.get(&c.schema_id).cloned().unwrap_or_default();
            links.channels.insert(
                c.id,
                Arc::new(ChannelMeta {
                    topic: c.topic,
                    schema,
                }),
            );
        }
        Record::Message { header, data } => {
            let channel = links
                .channels
                .get(&header.channel_id)
                .cloned()
                .ok_or_else(|| format!("message on undeclared channel {}", header.channel_id))?;
            report.messages += 1;
            return Ok(visit(Event::Message(Message {
                channel,
                sequence: header.sequence,
                log_time: header.log_time,
                data,
            })));
        }
        Record::Metadata(m) => return Ok(visit(Event::Metadata(m))),
        _ => {}
    }
    Ok(ControlFlow::Continue(()))
}

/// Reads one chunk whole, checks it, then hands on its records.
fn visit_chunk<'a, F>(
    body: &'a [u8],
    links: &mut Links,
    report: &mut ScanReport,
    visit: &mut F,
) -> Result<ControlFlow<()>, String>
where
    F: FnMut(Event<'a>) -> ControlFlow<()>,
{
    let (header, data) = match mcap::parse_record(op::CHUNK, body) {
        Ok(Record::Chunk { header, data }) => (header, data),
        Ok(_) => return Err("not a chunk".into()),
        Err(e) => return Err(format!("chunk header: {e}")),
    };
    let Cow::Borrowed(data) = data else {
        return Err("chunk data not borrowed from the file".into());
    };
    let records = decompress(&header.compression, data, header.uncompressed_size)?;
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
        let record = mcap::parse_record(opcode, rec)
            .map_err(|e| format!("record 0x{opcode:02x} inside the chunk at {pos}: {e}"))?
            .into_owned();
        if visit_record(record, links, report, visit)?.is_break() {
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
pub fn scan<'a, F>(bytes: &'a [u8], open_chunks: bool, mut visit: F) -> ScanReport
where
    F: FnMut(Event<'a>) -> ControlFlow<()>,
{
    let mut report = ScanReport {
        finished: bytes.len() >= 2 * mcap::MAGIC.len() && bytes.ends_with(mcap::MAGIC),
        ..ScanReport::default()
    };
    if !bytes.starts_with(mcap::MAGIC) {
        report.stopped = Some(Damage {
            offset: 0,
            what: "not an MCAP file (bad magic)".into(),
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
            op::CHUNK => visit_chunk(body, &mut links, &mut report, &mut visit),
            _ => match mcap::parse_record(opcode, body) {
                Ok(r) => visit_record(r, &mut links, &mut report, &mut visit),
                Err(e) => Err(format!("record 0x{opcode:02x}: {e}")),
            },
        };
        match flow {
            Ok(ControlFlow::Break(())) => break,
            Ok(ControlFlow::Continue(())) => {}
            Err(what) => report.skipped.push(Damage {
                offset: pos as u64,
                what,
            }),
        }
        pos = next;
    }
    report
}
