//! The scantag serial protocol, v1 (documented in `docs/serial-protocol.md`):
//! each frame is `version u8 | type u8 | payload_len u32 LE | payload |
//! crc32 u32 LE` (CRC-32/IEEE over everything before it), COBS-encoded and
//! terminated by one 0x00. [`encode`] writes frames; [`Decoder`] reads a
//! byte stream, resynchronises at every 0x00, and counts each kind of bad
//! frame instead of failing.

use serde::{Deserialize, Serialize};

/// Protocol version carried in every frame.
pub const PROTOCOL_VERSION: u8 = 1;
/// Largest payload accepted (a 4096×4096 u16 depth image plus header).
pub const MAX_PAYLOAD: usize = 4096 * 4096 * 2 + 64;
const HEADER: usize = 6;
const TRAILER: usize = 4;

/// Frame type codes.
pub mod code {
    /// Host → device: hello (payload: protocol version u8).
    pub const HELLO: u8 = 0x01;
    /// Device → host: sensor description.
    pub const INFO: u8 = 0x02;
    /// Host → device: start streaming.
    pub const START: u8 = 0x03;
    /// Host → device: stop streaming.
    pub const STOP: u8 = 0x04;
    /// Host → device: set frame rate (f32 Hz).
    pub const SET_RATE: u8 = 0x05;
    /// Device → host: command accepted (payload: the command's type).
    pub const ACK: u8 = 0x06;
    /// Device → host: command refused (type u8, reason).
    pub const NACK: u8 = 0x07;
    /// Device → host: a depth image.
    pub const DEPTH: u8 = 0x10;
    /// Device → host: periodic status.
    pub const STATUS: u8 = 0x11;
    /// Device → host: an error report.
    pub const ERROR: u8 = 0x12;
    /// Device → host: ground truth of a frame (simulators only; JSON).
    pub const GROUND_TRUTH: u8 = 0x13;
}

/// Sensor description sent in INFO.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SensorInfo {
    /// Model name.
    pub model: String,
    /// Firmware version.
    pub firmware: String,
    /// Image width, pixels.
    pub width: u16,
    /// Image height, pixels.
    pub height: u16,
    /// Focal length x, pixels.
    pub fx: f32,
    /// Focal length y, pixels.
    pub fy: f32,
    /// Principal point x, pixels.
    pub cx: f32,
    /// Principal point y, pixels.
    pub cy: f32,
    /// Metres per depth unit.
    pub depth_scale_m: f32,
    /// Highest frame rate, Hz.
    pub max_rate_hz: f32,
}

/// One depth image. `depth[v * width + u]`, 0 = no return.
#[derive(Debug, Clone, PartialEq)]
pub struct DepthImage {
    /// Device sequence number.
    pub seq: u32,
    /// Device timestamp, µs.
    pub device_time_us: u64,
    /// Width, pixels.
    pub width: u16,
    /// Height, pixels.
    pub height: u16,
    /// Depth in sensor units (see [`SensorInfo::depth_scale_m`]).
    pub depth: Vec<u16>,
}

/// A decoded frame.
#[derive(Debug, Clone, PartialEq)]
pub enum Frame {
    /// HELLO with the host's protocol version.
    Hello(u8),
    /// INFO.
    Info(SensorInfo),
    /// START.
    Start,
    /// STOP.
    Stop,
    /// SET_RATE, Hz.
    SetRate(f32),
    /// ACK of a command type.
    Ack(u8),
    /// NACK of a command type, with a reason.
    Nack(u8, String),
    /// DEPTH.
    Depth(DepthImage),
    /// STATUS: temperature °C, frames sent, frames dropped by the device.
    Status {
        /// Sensor temperature, °C.
        temperature_c: f32,
        /// Frames sent since START.
        frames_sent: u32,
        /// Frames the device could not send.
        frames_dropped: u32,
    },
    /// ERROR: code and message.
    Error(u16, String),
    /// Ground truth for frame `seq` (JSON text).
    GroundTruth(u32, String),
}

fn put_str(out: &mut Vec<u8>, s: &str) {
    let b = &s.as_bytes()[..s.len().min(255)];
    out.push(b.len() as u8);
    out.extend_from_slice(b);
}

impl Frame {
    /// The type code.
    pub fn code(&self) -> u8 {
        match self {
            Frame::Hello(_) => code::HELLO,
            Frame::Info(_) => code::INFO,
            Frame::Start => code::START,
            Frame::Stop => code::STOP,
            Frame::SetRate(_) => code::SET_RATE,
            Frame::Ack(_) => code::ACK,
            Frame::Nack(..) => code::NACK,
            Frame::Depth(_) => code::DEPTH,
            Frame::Status { .. } => code::STATUS,
            Frame::Error(..) => code::ERROR,
            Frame::GroundTruth(..) => code::GROUND_TRUTH,
        }
    }

    fn payload(&self) -> Vec<u8> {
        let mut p = Vec::new();
        match self {
            Frame::Hello(v) => p.push(*v),
            Frame::Info(i) => {
                put_str(&mut p, &i.model);
                put_str(&mut p, &i.firmware);
                p.extend(i.width.to_le_bytes());
                p.extend(i.height.to_le_bytes());
                for f in [i.fx, i.fy, i.cx, i.cy, i.depth_scale_m, i.max_rate_hz] {
                    p.extend(f.to_le_bytes());
                }
            }
            Frame::Start | Frame::Stop => {}
            Frame::SetRate(hz) => p.extend(hz.to_le_bytes()),
            Frame::Ack(c) => p.push(*c),
            Frame::Nack(c, why) => {
                p.push(*c);
                put_str(&mut p, why);
            }
            Frame::Depth(d) => {
                p.reserve(16 + d.depth.len() * 2);
                p.extend(d.seq.to_le_bytes());
                p.extend(d.device_time_us.to_le_bytes());
                p.extend(d.width.to_le_bytes());
                p.extend(d.height.to_le_bytes());
                for v in &d.depth {
                    p.extend(v.to_le_bytes());
                }
            }
            Frame::Status {
                temperature_c,
                frames_sent,
                frames_dropped,
            } => {
                p.extend(temperature_c.to_le_bytes());
                p.extend(frames_sent.to_le_bytes());
                p.extend(frames_dropped.to_le_bytes());
            }
            Frame::Error(c, m) => {
                p.extend(c.to_le_bytes());
                put_str(&mut p, m);
            }
            Frame::GroundTruth(seq, json) => {
                p.extend(seq.to_le_bytes());
                p.extend(json.as_bytes());
            }
        }
        p
    }
}

/// Encodes a frame for the wire: header, payload, CRC, COBS, 0x00.
pub fn encode(frame: &Frame) -> Vec<u8> {
    encode_raw(frame.code(), &frame.payload())
}

/// Encodes an arbitrary type code and payload (for tests and unknown types).
pub fn encode_raw(code: u8, payload: &[u8]) -> Vec<u8> {
    let mut raw = Vec::with_capacity(HEADER + payload.len() + TRAILER);
    raw.push(PROTOCOL_VERSION);
    raw.push(code);
    raw.extend((payload.len() as u32).to_le_bytes());
    raw.extend_from_slice(payload);
    let crc = crc32fast::hash(&raw);
    raw.extend(crc.to_le_bytes());
    let mut out = vec![0u8; cobs::max_encoding_length(raw.len()) + 1];
    let n = cobs::encode(&raw, &mut out);
    out.truncate(n);
    out.push(0);
    out
}

/// Why a frame was rejected.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum FrameError {
    /// COBS structure is broken (a flipped or dropped byte, usually).
    #[error("COBS framing error")]
    Framing,
    /// Shorter than header + CRC, or the length field disagrees.
    #[error("bad length: {0}")]
    Length(String),
    /// CRC mismatch.
    #[error("CRC mismatch (got {got:#010x}, computed {computed:#010x})")]
    Crc {
        /// CRC in the frame.
        got: u32,
        /// CRC of the bytes.
        computed: u32,
    },
    /// Another protocol version.
    #[error("protocol version {0} (this host speaks {PROTOCOL_VERSION})")]
    Version(u8),
    /// No delimiter within the largest legal frame.
    #[error("no delimiter within {0} bytes")]
    Oversize(usize),
    /// Known type, malformed payload.
    #[error("malformed {kind} payload: {why}")]
    Payload {
        /// Frame kind.
        kind: &'static str,
        /// What is wrong.
        why: String,
    },
}

/// What the decoder yields per delimited chunk.
#[derive(Debug, Clone, PartialEq)]
pub enum Decoded {
    /// A good frame.
    Frame(Frame),
    /// A well-formed frame of a type this host does not know: skipped.
    Unknown(u8),
    /// A bad frame and why.
    Bad(FrameError),
}

/// Counters of everything the decoder saw.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct DecoderStats {
    /// Good frames.
    pub frames: u64,
    /// Unknown types skipped.
    pub unknown: u64,
    /// COBS framing errors.
    pub framing: u64,
    /// Length errors.
    pub length: u64,
    /// CRC errors.
    pub crc: u64,
    /// Version mismatches.
    pub version: u64,
    /// Oversize runs without a delimiter.
    pub oversize: u64,
    /// Malformed payloads.
    pub payload: u64,
    /// Bytes consumed.
    pub bytes: u64,
}

impl DecoderStats {
    /// All rejected frames.
    pub fn bad(&self) -> u64 {
        self.framing + self.length + self.crc + self.version + self.oversize + self.payload
    }
}

/// Streaming decoder: feed bytes as they arrive, get frames out. Memory is
/// bounded by the largest legal encoded frame.
#[derive(Debug)]
pub struct Decoder {
    buf: Vec<u8>,
    discarding: bool,
    max_encoded: usize,
    /// Counters.
    pub stats: DecoderStats,
}

impl Default for Decoder {
    fn default() -> Self {
        Decoder::new(MAX_PAYLOAD)
    }
}

struct Reader<'a> {
    b: &'a [u8],
    kind: &'static str,
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8], FrameError> {
        if self.b.len() < n {
            return Err(FrameError::Payload {
                kind: self.kind,
                why: format!("{} bytes left, {n} needed", self.b.len()),
            });
        }
        let (h, t) = self.b.split_at(n);
        self.b = t;
        Ok(h)
    }
    fn u8(&mut self) -> Result<u8, FrameError> {
        Ok(self.take(1)?[0])
    }
    fn u16(&mut self) -> Result<u16, FrameError> {
        let b = self.take(2)?;
        Ok(u16::from_le_bytes([b[0], b[1]]))
    }
    fn u32(&mut self) -> Result<u32, FrameError> {
        let b = self.take(4)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }
    fn u64(&mut self) -> Result<u64, FrameError> {
        let b = self.take(8)?;
        Ok(u64::from_le_bytes([
            b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7],
        ]))
    }
    fn f32(&mut self) -> Result<f32, FrameError> {
        Ok(f32::from_bits(self.u32()?))
    }
    fn string(&mut self) -> Result<String, FrameError> {
        let n = self.u8()? as usize;
        let b = self.take(n)?;
        String::from_utf8(b.to_vec()).map_err(|_| FrameError::Payload {
            kind: self.kind,
            why: "string is not UTF-8".into(),
        })
    }
    fn done(&self) -> Result<(), FrameError> {
        if self.b.is_empty() {
            Ok(())
        } else {
            Err(FrameError::Payload {
                kind: self.kind,
                why: format!("{} trailing bytes", self.b.len()),
            })
        }
    }
}

fn parse_payload(code: u8, p: &[u8]) -> Option<Result<Frame, FrameError>> {
    let kind = match code {
        code::HELLO => "HELLO",
        code::INFO => "INFO",
        code::START => "START",
        code::STOP => "STOP",
        code::SET_RATE => "SET_RATE",
        code::ACK => "ACK",
        code::NACK => "NACK",
        code::DEPTH => "DEPTH",
        code::STATUS => "STATUS",
        code::ERROR => "ERROR",
        code::GROUND_TRUTH => "GROUND_TRUTH",
        _ => return None,
    };
    let mut r = Reader { b: p, kind };
    let f = (|| -> Result<Frame, FrameError> {
        let f = match code {
            code::HELLO => Frame::Hello(r.u8()?),
            code::INFO => Frame::Info(SensorInfo {
                model: r.string()?,
                firmware: r.string()?,
                width: r.u16()?,
                height: r.u16()?,
                fx: r.f32()?,
                fy: r.f32()?,
                cx: r.f32()?,
                cy: r.f32()?,
                depth_scale_m: r.f32()?,
                max_rate_hz: r.f32()?,
            }),
            code::START => Frame::Start,
            code::STOP => Frame::Stop,
            code::SET_RATE => Frame::SetRate(r.f32()?),
            code::ACK => Frame::Ack(r.u8()?),
            code::NACK => Frame::Nack(r.u8()?, r.string()?),
            code::DEPTH => {
                let seq = r.u32()?;
                let device_time_us = r.u64()?;
                let (width, height) = (r.u16()?, r.u16()?);
                let n = width as usize * height as usize;
                let raw = r.take(n * 2)?;
                let depth = raw
                    .chunks_exact(2)
                    .map(|c| u16::from_le_bytes([c[0], c[1]]))
                    .collect();
                Frame::Depth(DepthImage {
                    seq,
                    device_time_us,
                    width,
                    height,
                    depth,
                })
            }
            code::STATUS => Frame::Status {
                temperature_c: r.f32()?,
                frames_sent: r.u32()?,
                frames_dropped: r.u32()?,
            },
            code::ERROR => Frame::Error(r.u16()?, r.string()?),
            _ => {
                let seq = r.u32()?;
                let text = std::str::from_utf8(r.b).map_err(|_| FrameError::Payload {
                    kind,
                    why: "ground truth is not UTF-8".into(),
                })?;
                r.b = &[];
                Frame::GroundTruth(seq, text.to_string())
            }
        };
        r.done()?;
        Ok(f)
    })();
    Some(f)
}

impl Decoder {
    /// A decoder accepting payloads up to `max_payload` bytes.
    pub fn new(max_payload: usize) -> Decoder {
        Decoder {
            buf: Vec::new(),
            discarding: false,
            max_encoded: cobs::max_encoding_length(HEADER + max_payload + TRAILER),
            stats: DecoderStats::default(),
        }
    }

    /// Drops a partially received frame (after a reconnect); counters stay.
    /// A fresh connection starts at a frame boundary, so decoding resumes
    /// with the next byte.
    pub fn discard_partial(&mut self) {
        self.buf.clear();
        self.discarding = false;
    }

    /// Feeds bytes; calls `out` for every delimited chunk (good, unknown or bad).
    pub fn push(&mut self, bytes: &[u8], mut out: impl FnMut(Decoded)) {
        self.stats.bytes += bytes.len() as u64;
        let mut rest = bytes;
        while !rest.is_empty() {
            match rest.iter().position(|&b| b == 0) {
                Some(i) => {
                    if !self.discarding {
                        self.buf.extend_from_slice(&rest[..i]);
                        if !self.buf.is_empty() {
                            let d = self.finish_chunk();
                            out(d);
                        }
                    }
                    self.buf.clear();
                    self.discarding = false;
                    rest = &rest[i + 1..];
                }
                None => {
                    if !self.discarding {
                        self.buf.extend_from_slice(rest);
                        if self.buf.len() > self.max_encoded {
                            self.stats.oversize += 1;
                            out(Decoded::Bad(FrameError::Oversize(self.max_encoded)));
                            self.buf.clear();
                            self.buf.shrink_to(1 << 16);
                            self.discarding = true;
                        }
                    }
                    rest = &[];
                }
            }
        }
    }

    fn finish_chunk(&mut self) -> Decoded {
        let n = match cobs::decode_in_place(&mut self.buf) {
            Ok(n) => n,
            Err(_) => {
                self.stats.framing += 1;
                return Decoded::Bad(FrameError::Framing);
            }
        };
        let raw = &self.buf[..n];
        if raw.len() < HEADER + TRAILER {
            self.stats.length += 1;
            return Decoded::Bad(FrameError::Length(format!(
                "{} bytes is shorter than a frame",
                raw.len()
            )));
        }
        let (body, crc) = raw.split_at(raw.len() - TRAILER);
        let got = u32::from_le_bytes([crc[0], crc[1], crc[2], crc[3]]);
        let computed = crc32fast::hash(body);
        if got != computed {
            self.stats.crc += 1;
            return Decoded::Bad(FrameError::Crc { got, computed });
        }
        if body[0] != PROTOCOL_VERSION {
            self.stats.version += 1;
            return Decoded::Bad(FrameError::Version(body[0]));
        }
        let len = u32::from_le_bytes([body[2], body[3], body[4], body[5]]) as usize;
        if len != body.len() - HEADER {
            self.stats.length += 1;
            return Decoded::Bad(FrameError::Length(format!(
                "length field {len}, payload {}",
                body.len() - HEADER
            )));
        }
        match parse_payload(body[1], &body[HEADER..]) {
            None => {
                self.stats.unknown += 1;
                Decoded::Unknown(body[1])
            }
            Some(Ok(f)) => {
                self.stats.frames += 1;
                Decoded::Frame(f)
            }
            Some(Err(e)) => {
                self.stats.payload += 1;
                Decoded::Bad(e)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn sample_frames() -> Vec<Frame> {
        vec![
            Frame::Hello(1),
            Frame::Info(SensorInfo {
                model: "sim".into(),
                firmware: "1.0".into(),
                width: 4,
                height: 3,
                fx: 100.0,
                fy: 101.0,
                cx: 2.0,
                cy: 1.5,
                depth_scale_m: 0.001,
                max_rate_hz: 60.0,
            }),
            Frame::Start,
            Frame::SetRate(15.0),
            Frame::Ack(code::START),
            Frame::Nack(code::SET_RATE, "too fast".into()),
            Frame::Depth(DepthImage {
                seq: 7,
                device_time_us: 123_456_789,
                width: 4,
                height: 3,
                depth: (0..12).map(|i| i * 1000).collect(),
            }),
            Frame::Status {
                temperature_c: 41.5,
                frames_sent: 10,
                frames_dropped: 1,
            },
            Frame::Error(3, "overheat".into()),
            Frame::GroundTruth(7, "{\"label\":\"a\"}".into()),
        ]
    }

    fn decode_all(bytes: &[u8]) -> (Vec<Decoded>, DecoderStats) {
        let mut d = Decoder::default();
        let mut v = Vec::new();
        d.push(bytes, |x| v.push(x));
        (v, d.stats)
    }

    #[test]
    fn every_frame_round_trips_and_unknown_is_skipped() {
        let mut wire = Vec::new();
        for f in sample_frames() {
            wire.extend(encode(&f));
        }
        wire.extend(encode_raw(0x7f, b"future"));
        wire.extend(encode(&Frame::Stop));
        let (out, stats) = decode_all(&wire);
        let mut expect: Vec<Decoded> = sample_frames().into_iter().map(Decoded::Frame).collect();
        expect.push(Decoded::Unknown(0x7f));
        expect.push(Decoded::Frame(Frame::Stop));
        assert_eq!(out, expect);
        assert_eq!((stats.frames, stats.unknown, stats.bad()), (11, 1, 0));
    }

    #[test]
    fn corruption_is_counted_and_the_next_frame_survives() {
        let good = encode(&Frame::SetRate(30.0));
        let mut flipped = encode(&Frame::Depth(DepthImage {
            seq: 1,
            device_time_us: 2,
            width: 2,
            height: 2,
            depth: vec![1, 2, 3, 4],
        }));
        flipped[5] ^= 0x10;
        let mut wire = flipped;
        wire.extend(&good);
        let truncated = &encode(&Frame::Start)[..3];
        wire.extend(truncated);
        wire.push(0);
        wire.extend(&good);
        let (out, stats) = decode_all(&wire);
        let goods = out
            .iter()
            .filter(|d| **d == Decoded::Frame(Frame::SetRate(30.0)))
            .count();
        assert_eq!(goods, 2);
        assert_eq!(stats.bad(), 2, "{stats:?}");
        // Byte-at-a-time feeding gives the same result (streaming = batch).
        let mut d = Decoder::default();
        let mut v = Vec::new();
        for b in &wire {
            d.push(std::slice::from_ref(b), |x| v.push(x));
        }
        assert_eq!(v, out);
    }

    #[test]
    fn oversize_garbage_is_bounded() {
        let mut d = Decoder::new(16);
        let mut bad = 0;
        d.push(&[0x55; 10_000], |x| {
            bad += matches!(x, Decoded::Bad(FrameError::Oversize(_))) as usize
        });
        assert_eq!(bad, 1);
        assert!(d.buf.capacity() <= 1 << 16);
        let mut got = Vec::new();
        d.push(&[0], |x| got.push(x));
        d.push(&encode(&Frame::Start), |x| got.push(x));
        assert_eq!(got, vec![Decoded::Frame(Frame::Start)]);
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(512))]
        /// The decoder never panics on arbitrary bytes, and good frames
        /// after garbage and a delimiter are always recovered.
        #[test]
        fn arbitrary_bytes_never_panic(garbage in prop::collection::vec(any::<u8>(), 0..2000)) {
            let mut wire = garbage.clone();
            wire.push(0);
            wire.extend(encode(&Frame::Ack(3)));
            let (out, stats) = decode_all(&wire);
            prop_assert_eq!(out.last(), Some(&Decoded::Frame(Frame::Ack(3))));
            prop_assert_eq!(stats.bytes, wire.len() as u64);
        }

        #[test]
        fn random_flips_never_yield_a_wrong_frame(seed in any::<u64>(), flips in 1usize..4) {
            use rand::{Rng, SeedableRng};
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            let frames = sample_frames();
            let mut wire = Vec::new();
            for f in &frames { wire.extend(encode(f)); }
            for _ in 0..flips {
                let i = rng.random_range(0..wire.len());
                wire[i] ^= 1 << rng.random_range(0..8);
            }
            let (out, _) = decode_all(&wire);
            for d in out {
                if let Decoded::Frame(f) = d {
                    prop_assert!(frames.contains(&f), "corrupted frame accepted: {f:?}");
                }
            }
        }
    }
}
