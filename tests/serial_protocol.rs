//! docs/serial-protocol.md, rule by rule, against firmware-sim on a real
//! pty (#14): a raw client speaks the protocol frame by frame and checks
//! each reply the document promises — HELLO first, one reply per command
//! with a NACK for everything malformed, `seq` and `device_time_us`
//! semantics (rate changes, STOP/START, stalls, link drops), STATUS cadence,
//! ERROR after a stall, ground truth per frame — and the framing rule that
//! a corrupted delimiter costs at most two frames.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a panic is the failure report

mod common;

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use common::start_sim;
use scantag::sensor::protocol::{
    code, encode, encode_raw, Decoded, Decoder, DepthImage, Frame, FrameError,
};

/// A host that sends and reads single frames.
struct Raw {
    port: Box<dyn serialport::SerialPort>,
    decoder: Decoder,
    queue: VecDeque<Decoded>,
}

impl Raw {
    fn open(path: &str) -> Raw {
        Raw {
            port: serialport::new(path, 921_600)
                .timeout(Duration::from_millis(20))
                .open()
                .unwrap(),
            decoder: Decoder::default(),
            queue: VecDeque::new(),
        }
    }

    fn send(&mut self, bytes: &[u8]) {
        self.port.write_all(bytes).unwrap();
        self.port.flush().unwrap();
    }

    /// The next decoded item within `within`, or `None`. A read error (the
    /// device closed the link) also ends with `None`.
    fn next(&mut self, within: Duration) -> Option<Decoded> {
        let t0 = Instant::now();
        let mut buf = [0u8; 65536];
        while self.queue.is_empty() && t0.elapsed() < within {
            match self.port.read(&mut buf) {
                Ok(n) if n > 0 => {
                    let q = &mut self.queue;
                    self.decoder.push(&buf[..n], |d| q.push_back(d));
                }
                Ok(_) => {}
                Err(e) if e.kind() == std::io::ErrorKind::TimedOut => {}
                Err(_) => return None,
            }
        }
        self.queue.pop_front()
    }

    /// The next good frame that is not DEPTH/GROUND_TRUTH/STATUS (a reply).
    fn reply(&mut self) -> Frame {
        let t0 = Instant::now();
        while t0.elapsed() < Duration::from_secs(3) {
            match self.next(Duration::from_secs(3)) {
                Some(Decoded::Frame(
                    Frame::Depth(_) | Frame::GroundTruth(..) | Frame::Status { .. },
                )) => {}
                Some(Decoded::Frame(f)) => return f,
                Some(other) => panic!("the device sent {other:?}"),
                None => break,
            }
        }
        panic!("no reply within 3 s")
    }

    /// The next DEPTH frame, with the GROUND_TRUTH that came just before it
    /// and any STATUS/ERROR frames seen on the way.
    fn depth(&mut self) -> (DepthImage, Option<(u32, String)>, Vec<Frame>) {
        let (mut truth, mut other) = (None, Vec::new());
        loop {
            match self.next(Duration::from_secs(3)) {
                Some(Decoded::Frame(Frame::Depth(d))) => return (d, truth, other),
                Some(Decoded::Frame(Frame::GroundTruth(s, j))) => truth = Some((s, j)),
                Some(Decoded::Frame(f)) => other.push(f),
                Some(d) => panic!("the device sent {d:?}"),
                None => panic!("no DEPTH within 3 s (saw {other:?})"),
            }
        }
    }
}

fn sim(extra: &[&str]) -> common::Sim {
    let mut args = vec![
        "--seed",
        "3",
        "--width",
        "80",
        "--height",
        "60",
        "--max-fps",
        "120",
    ];
    args.extend_from_slice(extra);
    start_sim(&args)
}

#[test]
fn hello_comes_first_and_every_bad_command_gets_one_nack() {
    let s = sim(&[]);
    let mut h = Raw::open(&s.port);
    let nack = |f: Frame| match f {
        Frame::Nack(t, why) => (t, why),
        other => panic!("expected a NACK, got {other:?}"),
    };
    // START and SET_RATE before HELLO.
    h.send(&encode(&Frame::Start));
    let (t, why) = nack(h.reply());
    assert_eq!(t, code::START);
    assert!(why.contains("HELLO"), "{why}");
    h.send(&encode(&Frame::SetRate(30.0)));
    assert_eq!(nack(h.reply()).0, code::SET_RATE);
    // An unreadable frame (bad CRC), an unknown type, a device → host type.
    let mut bad = encode(&Frame::Stop);
    bad[2] ^= 0x40;
    h.send(&bad);
    let (t, why) = nack(h.reply());
    assert_eq!(t, 0x00, "{why}");
    assert!(why.contains("unreadable"), "{why}");
    h.send(&encode_raw(0x7e, b"?"));
    let (t, why) = nack(h.reply());
    assert_eq!(t, 0x7e);
    assert!(why.contains("unknown"), "{why}");
    h.send(&encode(&Frame::Ack(code::START)));
    assert_eq!(nack(h.reply()), (code::ACK, "not a command".to_string()));
    // HELLO with another version, then ours.
    h.send(&encode(&Frame::Hello(2)));
    assert_eq!(nack(h.reply()).0, code::HELLO);
    h.send(&encode(&Frame::Hello(1)));
    let Frame::Info(info) = h.reply() else {
        panic!("HELLO(1) answers INFO")
    };
    assert_eq!((info.width, info.height, info.max_rate_hz), (80, 60, 120.0));
    // Rates outside (0, max_rate_hz] are refused, inside accepted.
    for hz in [0.0f32, -5.0, 121.0, f32::NAN] {
        h.send(&encode(&Frame::SetRate(hz)));
        assert_eq!(nack(h.reply()).0, code::SET_RATE, "{hz}");
    }
    h.send(&encode(&Frame::SetRate(60.0)));
    assert!(matches!(h.reply(), Frame::Ack(code::SET_RATE)));
    // Exactly one reply each: nothing else is waiting.
    assert!(h.next(Duration::from_millis(300)).is_none());
}

fn stream(h: &mut Raw, hz: f32) {
    h.send(&encode(&Frame::Hello(1)));
    assert!(matches!(h.reply(), Frame::Info(_)));
    h.send(&encode(&Frame::SetRate(hz)));
    assert!(matches!(h.reply(), Frame::Ack(code::SET_RATE)));
    h.send(&encode(&Frame::Start));
    assert!(matches!(h.reply(), Frame::Ack(code::START)));
}

#[test]
fn seq_and_device_clock_follow_the_document() {
    let s = sim(&[]);
    let mut h = Raw::open(&s.port);
    stream(&mut h, 60.0);
    let (mut last_seq, mut last_t) = (None::<u32>, 0u64);
    let mut statuses = 0;
    let t0 = Instant::now();
    for i in 0..150u32 {
        let (d, truth, other) = h.depth();
        statuses += other
            .iter()
            .filter(|f| matches!(f, Frame::Status { .. }))
            .count();
        // Each DEPTH preceded by its ground truth.
        let (ts, json) = truth.expect("GROUND_TRUTH before DEPTH");
        assert_eq!(ts, d.seq);
        let v: serde_json::Value = serde_json::from_str(&json).unwrap();
        assert_eq!(v["seq"], serde_json::json!(d.seq));
        assert_eq!(v["camera_from_world"].as_array().map(Vec::len), Some(16));
        assert!(v["label"].as_str().is_some_and(|l| !l.is_empty()));
        // seq +1 per frame from 0; the clock 1e6/60 µs apart.
        assert_eq!(d.seq, last_seq.map_or(0, |s| s + 1));
        if last_seq.is_some() {
            let dt = d.device_time_us - last_t;
            assert!((16_666..=16_667).contains(&dt), "frame {i}: {dt} µs");
        }
        last_seq = Some(d.seq);
        last_t = d.device_time_us;
    }
    // STATUS once a second while streaming.
    let secs = t0.elapsed().as_secs_f64();
    assert!(
        (statuses as f64 - secs).abs() <= 1.5,
        "{statuses} STATUS frames in {secs:.1} s"
    );
    // A higher rate: the clock never goes back, spacing follows the rate.
    h.send(&encode(&Frame::SetRate(120.0)));
    let mut acked = false;
    for _ in 0..30 {
        let (d, _, other) = h.depth();
        acked |= other
            .iter()
            .any(|f| matches!(f, Frame::Ack(code::SET_RATE)));
        assert!(d.device_time_us > last_t, "clock went back");
        assert_eq!(d.seq, last_seq.unwrap() + 1);
        let dt = d.device_time_us - last_t;
        (last_seq, last_t) = (Some(d.seq), d.device_time_us);
        if acked && dt < 16_000 {
            assert!((8_333..=8_334).contains(&dt), "{dt} µs at 120 Hz");
        }
    }
    assert!(acked);
    // STOP, wait, START: seq continues; the clock has run meanwhile; no
    // STATUS while stopped.
    h.send(&encode(&Frame::Stop));
    let t_stop = Instant::now();
    while !matches!(h.reply(), Frame::Ack(code::STOP)) {}
    let mut quiet = Vec::new();
    while let Some(d) = h.next(Duration::from_millis(1500)) {
        quiet.push(d);
    }
    assert!(
        quiet
            .iter()
            .all(|d| matches!(d, Decoded::Frame(Frame::Depth(_) | Frame::GroundTruth(..)))),
        "only in-flight frames after STOP: {quiet:?}"
    );
    for d in &quiet {
        if let Decoded::Frame(Frame::Depth(d)) = d {
            (last_seq, last_t) = (Some(d.seq), d.device_time_us);
        }
    }
    h.send(&encode(&Frame::Start));
    let (d, _, _) = h.depth();
    assert_eq!(
        d.seq,
        last_seq.unwrap() + 1,
        "STOP/START does not reset seq"
    );
    let waited = t_stop.elapsed().as_micros() as u64;
    assert!(
        d.device_time_us >= last_t + waited / 2,
        "the clock ran while stopped"
    );
}

#[test]
fn a_stall_is_reported_and_the_clock_runs_through_it() {
    let s = sim(&["--fps", "60", "--stall-every", "10", "--stall-ms", "300"]);
    let mut h = Raw::open(&s.port);
    stream(&mut h, 60.0);
    let mut prev: Option<DepthImage> = None;
    let mut errors = 0;
    for _ in 0..25 {
        let (d, _, other) = h.depth();
        for f in &other {
            if let Frame::Error(c, m) = f {
                assert_eq!(*c, 0x0001);
                assert!(m.contains("300 ms"), "{m}");
                errors += 1;
            }
        }
        if let Some(p) = &prev {
            let dt = d.device_time_us - p.device_time_us;
            if d.seq % 10 == 0 {
                assert!(dt >= 300_000, "frame {} after a stall: {dt} µs", d.seq);
            } else {
                assert!(dt < 20_000, "frame {}: {dt} µs", d.seq);
            }
        }
        prev = Some(d);
    }
    assert_eq!(errors, 2, "stalls after frames 9 and 19");
}

#[test]
fn seq_and_clock_continue_across_a_link_drop() {
    let dir = tempfile::tempdir().unwrap();
    let link = dir.path().join("sensor");
    let link_s = link.to_string_lossy().to_string();
    let _s = sim(&[
        "--disconnect-every",
        "10",
        "--down-ms",
        "300",
        "--link",
        &link_s,
    ]);
    let mut h = Raw::open(&link_s);
    stream(&mut h, 60.0);
    // Read until the device drops the link (after frame 9; frames still in
    // the pty when it closes are lost with it).
    let mut last: Option<DepthImage> = None;
    while let Some(d) = h.next(Duration::from_secs(3)) {
        if let Decoded::Frame(Frame::Depth(d)) = d {
            last = Some(d);
        }
    }
    let last = last.expect("frames before the drop");
    assert!(last.seq <= 9, "{}", last.seq);
    let t0 = Instant::now();
    let mut h = loop {
        std::thread::sleep(Duration::from_millis(100));
        if let Ok(p) = serialport::new(&link_s, 921_600)
            .timeout(Duration::from_millis(20))
            .open()
        {
            break Raw {
                port: p,
                decoder: Decoder::default(),
                queue: VecDeque::new(),
            };
        }
        assert!(
            t0.elapsed() < Duration::from_secs(5),
            "the device did not come back"
        );
    };
    stream(&mut h, 60.0);
    let (d, _, _) = h.depth();
    assert_eq!(d.seq, 10, "seq continues across the link drop");
    assert!(
        d.device_time_us >= last.device_time_us + 300_000,
        "the clock ran while the link was down"
    );
}

#[test]
fn a_corrupted_delimiter_costs_at_most_the_two_frames_beside_it() {
    let frames: Vec<Vec<u8>> = (0..5u8).map(|i| encode(&Frame::Ack(i))).collect();
    // Replace the delimiter after frame 2 with a non-zero byte.
    let mut stream = Vec::new();
    for (i, f) in frames.iter().enumerate() {
        stream.extend_from_slice(f);
        if i == 2 {
            *stream.last_mut().unwrap() = 0x55;
        }
    }
    let mut dec = Decoder::default();
    let mut out = Vec::new();
    dec.push(&stream, |d| out.push(d));
    let good: Vec<u8> = out
        .iter()
        .filter_map(|d| match d {
            Decoded::Frame(Frame::Ack(i)) => Some(*i),
            _ => None,
        })
        .collect();
    assert_eq!(good, [0, 1, 4], "frames 2 and 3 merged into one bad frame");
    let bad = out.iter().filter(|d| matches!(d, Decoded::Bad(_))).count();
    assert_eq!(bad, 1, "{out:?}");
    // A flipped byte inside a frame costs that frame only.
    let mut stream: Vec<u8> = frames.concat();
    stream[frames[0].len() + 2] ^= 0x08;
    let mut out = Vec::new();
    Decoder::default().push(&stream, |d| out.push(d));
    assert_eq!(
        out.iter()
            .filter(|d| matches!(d, Decoded::Frame(_)))
            .count(),
        4
    );
    assert!(
        matches!(
            out[1],
            Decoded::Bad(FrameError::Crc { .. } | FrameError::Framing)
        ),
        "{out:?}"
    );
}
