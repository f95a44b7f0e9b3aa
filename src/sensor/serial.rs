//! The serial source: opens a USB-serial (or pty) device, handshakes
//! (HELLO → INFO, START → ACK), decodes DEPTH frames, unprojects them with
//! the device's intrinsics, and survives the cable: bad frames are counted
//! and skipped, sequence gaps counted, and a disconnect is followed by
//! reconnection with exponential backoff (100 ms doubling to 2 s) until a
//! budget runs out.

use std::collections::VecDeque;
use std::io::{Read, Write};
use std::path::PathBuf;
use std::time::{Duration, Instant};

use super::depth::{unproject_into, Intrinsics};
use super::protocol::{code, encode, Decoded, Decoder, Frame, SensorInfo, PROTOCOL_VERSION};
use super::source::{SensorFrame, Source, SourceStats};
use super::url_query::{number, pairs};
use crate::cloud::PointCloud;
use crate::{Error, Result};

/// Settings of a serial source, usually parsed from a URL
/// `serial:///dev/ttyACM0?baud=921600&id=front&reconnect_s=30&rate=30`.
#[derive(Debug, Clone, PartialEq)]
pub struct SerialConfig {
    /// Device path.
    pub path: PathBuf,
    /// Baud rate (ignored by ptys and USB CDC, but set).
    pub baud: u32,
    /// Sensor id for the frames.
    pub id: String,
    /// How long to keep trying to reconnect before giving up.
    pub reconnect_budget: Duration,
    /// Frame rate to request with SET_RATE, if any.
    pub rate_hz: Option<f32>,
    /// Handshake timeout.
    pub handshake_timeout: Duration,
}

impl SerialConfig {
    /// Parses `serial://PATH[?key=value&...]`.
    ///
    /// # Errors
    /// [`Error::InvalidParameter`] naming the bad part.
    pub fn from_url(url: &str) -> Result<SerialConfig> {
        let rest = url
            .strip_prefix("serial://")
            .ok_or_else(|| Error::invalid("source", format!("`{url}` is not a serial:// URL")))?;
        let (path, query) = rest.split_once('?').unwrap_or((rest, ""));
        if path.is_empty() {
            return Err(Error::invalid("source", format!("`{url}` names no device")));
        }
        let mut c = SerialConfig {
            path: PathBuf::from(path),
            baud: 921_600,
            id: path.rsplit('/').next().unwrap_or("serial").to_string(),
            reconnect_budget: Duration::from_secs(30),
            rate_hz: None,
            handshake_timeout: Duration::from_secs(3),
        };
        for (k, v) in pairs(query)? {
            // Zero is a budget for reconnecting (none), not a baud rate, a
            // frame rate or a handshake time: those would fail every open.
            let num = || number(k, v, false);
            let positive = || number(k, v, true);
            match k {
                "baud" => {
                    c.baud = v.parse::<u32>().ok().filter(|&b| b > 0).ok_or_else(|| {
                        Error::invalid("source", format!("baud=`{v}` is not a positive integer"))
                    })?
                }
                "id" => c.id = v.to_string(),
                "reconnect_s" => c.reconnect_budget = Duration::from_secs_f64(num()?),
                "rate" => c.rate_hz = Some(positive()? as f32),
                "handshake_s" => c.handshake_timeout = Duration::from_secs_f64(positive()?),
                other => {
                    return Err(Error::invalid(
                        "source",
                        format!("unknown serial option `{other}`"),
                    ))
                }
            }
        }
        Ok(c)
    }
}

/// A connected (or reconnecting) serial depth sensor.
pub struct SerialSource {
    config: SerialConfig,
    port: Option<Box<dyn serialport::SerialPort>>,
    decoder: Decoder,
    pending: VecDeque<Frame>,
    info: Option<SensorInfo>,
    last_seq: Option<u32>,
    ground_truth: VecDeque<(u32, String)>,
    stats: SourceStats,
    buf: Vec<u8>,
    cloud: PointCloud,
}

/// Ground-truth frames kept waiting for their depth frame.
const MAX_PENDING_TRUTH: usize = 64;

fn is_disconnect(e: &std::io::Error) -> bool {
    !matches!(
        e.kind(),
        std::io::ErrorKind::TimedOut
            | std::io::ErrorKind::Interrupted
            | std::io::ErrorKind::WouldBlock
    )
}

impl SerialSource {
    /// Opens the device and handshakes.
    ///
    /// # Errors
    /// When the device cannot be opened or does not answer within the
    /// handshake timeout.
    pub fn open(config: SerialConfig) -> Result<SerialSource> {
        let mut s = SerialSource {
            config,
            port: None,
            decoder: Decoder::default(),
            pending: VecDeque::new(),
            info: None,
            last_seq: None,
            ground_truth: VecDeque::new(),
            stats: SourceStats::default(),
            buf: vec![0u8; 1 << 16],
            cloud: PointCloud::default(),
        };
        s.connect()?;
        Ok(s)
    }

    /// The device's INFO.
    pub fn info(&self) -> Option<&SensorInfo> {
        self.info.as_ref()
    }

    /// Decoder counters (per kind of bad frame).
    pub fn decoder_stats(&self) -> super::protocol::DecoderStats {
        self.decoder.stats
    }

    fn io_err(&self, e: impl std::fmt::Display) -> Error {
        Error::io(&self.config.path, std::io::Error::other(e.to_string()))
    }

    /// The device broke the handshake (not an I/O failure of the link).
    fn protocol_err(&self, message: impl Into<String>) -> Error {
        Error::Protocol {
            device: self.config.path.clone(),
            message: message.into(),
        }
    }

    fn send(&mut self, f: &Frame) -> Result<()> {
        let bytes = encode(f);
        let port = self
            .port
            .as_mut()
            .ok_or_else(|| Error::io(&self.config.path, std::io::Error::other("not connected")))?;
        port.write_all(&bytes)
            .map_err(|e| Error::io(&self.config.path, e))?;
        port.flush().map_err(|e| Error::io(&self.config.path, e))
    }

    /// Reads once (up to the port timeout) and decodes into `pending`.
    /// Returns false on a disconnect.
    fn pump(&mut self) -> bool {
        let Some(port) = self.port.as_mut() else {
            return false;
        };
        match port.read(&mut self.buf) {
            Ok(0) => false,
            Ok(n) => {
                let before = self.decoder.stats;
                let pending = &mut self.pending;
                self.decoder.push(&self.buf[..n], |d| {
                    if let Decoded::Frame(f) = d {
                        pending.push_back(f);
                    }
                });
                let after = self.decoder.stats;
                let bad = after.bad() - before.bad();
                if bad > 0 {
                    tracing::debug!(sensor = %self.config.id, bad, "bad frames skipped");
                }
                self.stats.bad_frames = after.bad();
                self.stats.unknown_frames = after.unknown;
                true
            }
            Err(e) if !is_disconnect(&e) => true,
            Err(e) => {
                tracing::warn!(sensor = %self.config.id, error = %e, "serial read failed");
                false
            }
        }
    }

    fn wait_for(&mut self, want: impl Fn(&Frame) -> bool, timeout: Duration) -> Result<Frame> {
        let deadline = Instant::now() + timeout;
        loop {
            while let Some(f) = self.pending.pop_front() {
                if want(&f) {
                    return Ok(f);
                }
                if let Frame::Nack(c, why) = &f {
                    return Err(
                        self.protocol_err(format!("device refused command {c:#04x}: {why}"))
                    );
                }
            }
            if Instant::now() > deadline {
                return Err(
                    self.protocol_err(format!("no answer within {timeout:?} during the handshake"))
                );
            }
            if !self.pump() {
                return Err(self.protocol_err("disconnected during the handshake"));
            }
        }
    }

    fn connect(&mut self) -> Result<()> {
        let port = serialport::new(self.config.path.to_string_lossy(), self.config.baud)
            .timeout(Duration::from_millis(100))
            .open()
            .map_err(|e| self.io_err(e))?;
        self.port = Some(port);
        self.pending.clear();
        // Keep the counters across reconnects; drop a half-received frame.
        self.decoder.discard_partial();
        let timeout = self.config.handshake_timeout;
        self.send(&Frame::Hello(PROTOCOL_VERSION))?;
        let info = match self.wait_for(|f| matches!(f, Frame::Info(_)), timeout)? {
            Frame::Info(i) => i,
            _ => return Err(self.protocol_err("unexpected handshake frame")),
        };
        if let Some(hz) = self.config.rate_hz {
            self.send(&Frame::SetRate(hz))?;
            self.wait_for(|f| *f == Frame::Ack(code::SET_RATE), timeout)?;
        }
        self.send(&Frame::Start)?;
        self.wait_for(|f| *f == Frame::Ack(code::START), timeout)?;
        tracing::info!(sensor = %self.config.id, model = %info.model, width = info.width, height = info.height, "serial sensor streaming");
        self.info = Some(info);
        Ok(())
    }

    fn reconnect(&mut self) -> Result<()> {
        self.port = None;
        let start = Instant::now();
        let mut wait = Duration::from_millis(100);
        loop {
            std::thread::sleep(wait);
            match self.connect() {
                Ok(()) => {
                    self.stats.reconnects += 1;
                    // `seq` continues across a link drop while the device
                    // runs (frames captured meanwhile are a gap, counted as
                    // lost); a device that restarted begins again at 0, a
                    // backwards jump, which the gap test below never counts
                    // (docs/serial-protocol.md, "Sequence and clock").
                    return Ok(());
                }
                Err(e) => {
                    tracing::debug!(sensor = %self.config.id, error = %e, "reconnect failed");
                    if start.elapsed() > self.config.reconnect_budget {
                        return Err(Error::io(
                            &self.config.path,
                            std::io::Error::other(format!(
                                "sensor gone: no reconnection within {:?} (last error: {e})",
                                self.config.reconnect_budget
                            )),
                        ));
                    }
                    wait = (wait * 2).min(Duration::from_secs(2));
                }
            }
        }
    }
}

impl Source for SerialSource {
    fn next_frame(&mut self) -> Result<Option<SensorFrame>> {
        let mut idle_since = Instant::now();
        loop {
            while let Some(f) = self.pending.pop_front() {
                match f {
                    Frame::GroundTruth(seq, json) => {
                        self.ground_truth.push_back((seq, json));
                        if self.ground_truth.len() > MAX_PENDING_TRUTH {
                            self.ground_truth.pop_front();
                        }
                    }
                    Frame::Depth(img) => {
                        let Some(info) = &self.info else { continue };
                        if img.width != info.width || img.height != info.height {
                            self.stats.bad_frames += 1;
                            continue;
                        }
                        if let Some(last) = self.last_seq {
                            let gap = img.seq.wrapping_sub(last).wrapping_sub(1);
                            if gap < u32::MAX / 2 {
                                self.stats.missing_frames += gap as u64;
                            }
                        }
                        self.last_seq = Some(img.seq);
                        let intrinsics = Intrinsics::from(info);
                        unproject_into(&img, &intrinsics, &mut self.cloud);
                        let truth = self
                            .ground_truth
                            .iter()
                            .position(|(s, _)| *s == img.seq)
                            .and_then(|i| self.ground_truth.remove(i))
                            .map(|(_, j)| j);
                        self.stats.frames += 1;
                        return Ok(Some(SensorFrame {
                            sensor: self.config.id.clone(),
                            seq: img.seq as u64,
                            stamp_ns: img.device_time_us * 1000,
                            width: img.width,
                            height: img.height,
                            cloud: std::mem::take(&mut self.cloud),
                            ground_truth: truth,
                            depth: Some(std::sync::Arc::new(img)),
                            intrinsics: Some(intrinsics),
                            members: Vec::new(),
                            member_depth: Vec::new(),
                        }));
                    }
                    Frame::Error(c, m) => {
                        tracing::warn!(sensor = %self.config.id, code = c, message = %m, "device error")
                    }
                    Frame::Status {
                        temperature_c,
                        frames_sent,
                        frames_dropped,
                    } => {
                        tracing::debug!(sensor = %self.config.id, temperature_c, frames_sent, frames_dropped, "device status")
                    }
                    Frame::Nack(t, why) => {
                        tracing::warn!(sensor = %self.config.id, command = t, reason = %why, "device refused a command")
                    }
                    _ => {}
                }
            }
            if !self.pump() {
                tracing::warn!(sensor = %self.config.id, "disconnected; reconnecting");
                self.reconnect()?;
                idle_since = Instant::now();
            } else if idle_since.elapsed() > Duration::from_secs(1) && self.pending.is_empty() {
                self.stats.stalls += 1;
                idle_since = Instant::now();
            }
        }
    }

    fn stats(&self) -> SourceStats {
        self.stats
    }

    fn id(&self) -> &str {
        &self.config.id
    }
}

impl Drop for SerialSource {
    fn drop(&mut self) {
        // Best effort: tell the device to stop streaming.
        if self.port.is_some() {
            let _ = self.send(&Frame::Stop);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn urls_parse_and_bad_ones_are_refused() {
        let c =
            SerialConfig::from_url("serial:///dev/ttyACM0?baud=115200&id=front&rate=15").unwrap();
        assert_eq!(c.path, PathBuf::from("/dev/ttyACM0"));
        assert_eq!(
            (c.baud, c.id.as_str(), c.rate_hz),
            (115200, "front", Some(15.0))
        );
        assert_eq!(
            SerialConfig::from_url("serial:///dev/pts/4").unwrap().id,
            "4"
        );
        for bad in [
            "tcp://x",
            "serial://",
            "serial:///dev/x?baud=fast",
            "serial:///dev/x?color=red",
            "serial:///dev/x?baud",
        ] {
            assert!(SerialConfig::from_url(bad).is_err(), "{bad}");
        }
    }
}
