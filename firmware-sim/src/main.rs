//! firmware-sim: a simulated USB-serial time-of-flight camera. It opens a
//! pseudo-terminal pair (or a given device), prints `PORT <path>` on stdout,
//! and speaks the scantag serial protocol (docs/serial-protocol.md) on it:
//! HELLO → INFO, START/STOP/SET_RATE → ACK/NACK, then DEPTH frames rendered
//! by ray casting the scene from the sensor pose with a ToF noise model,
//! each preceded by a GROUND_TRUTH frame, STATUS once a second while
//! streaming, ERROR after a stall. Every rule of the document is followed
//! here and held by a test in tests/serial_sim.rs (#14): HELLO before
//! START/SET_RATE, a NACK for every malformed or unknown command, `seq`
//! continuing across link drops, `device_time_us` a monotonic device clock.
//! Fault injection flags corrupt the link on purpose so hosts can be tested
//! against a flaky cable.

mod scene;

use std::io::{Read, Write};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::Context;
use clap::Parser;
use rand::{Rng, SeedableRng};
use serialport::{SerialPort, TTYPort};

use scantag::sensor::protocol::{
    code, encode, Decoded, Decoder, DepthImage, Frame, SensorInfo, PROTOCOL_VERSION,
};
use scantag::sensor::simulate::{ray_cast, sensor_depth, Camera, Noise, DEPTH_SCALE_M};

/// NACK type for a frame that could not be read (bad COBS, CRC, length,
/// version): its type is unknown, so the NACK names none (docs/serial-protocol.md).
const NACK_UNREADABLE: u8 = 0x00;
/// ERROR code: capture stalled (the message says for how long).
const ERROR_STALL: u16 = 0x0001;
/// STATUS cadence while streaming.
const STATUS_PERIOD: Duration = Duration::from_secs(1);

/// Simulated serial depth sensor.
#[derive(Debug, Parser)]
#[command(version, about)]
struct Args {
    /// Serve on this device instead of a new pty pair.
    #[arg(long)]
    device: Option<PathBuf>,
    /// Keep a symlink at this path pointing at the current pty (stable across --disconnect-every).
    #[arg(long)]
    link: Option<PathBuf>,
    /// Image width, pixels.
    #[arg(long, default_value_t = 320)]
    width: usize,
    /// Image height, pixels.
    #[arg(long, default_value_t = 240)]
    height: usize,
    /// Horizontal field of view, degrees.
    #[arg(long, default_value_t = 70.0)]
    hfov: f64,
    /// Frame rate, Hz (until the host sends SET_RATE).
    #[arg(long, default_value_t = 30.0)]
    fps: f64,
    /// Highest rate SET_RATE accepts, Hz.
    #[arg(long, default_value_t = 60.0)]
    max_fps: f64,
    /// Link rate in bits/s (10 bits per byte, as 8N1); 0 = as fast as the pty takes.
    #[arg(long, default_value_t = 0)]
    link_bps: u64,
    /// Sensor position, world metres (Z up; Anny faces −Y).
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "0,-2.6,0.1",
        allow_hyphen_values = true
    )]
    eye: Vec<f64>,
    /// Point the sensor looks at.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "0,0,0",
        allow_hyphen_values = true
    )]
    target: Vec<f64>,
    /// Scene: a static mesh file.
    #[arg(long, conflicts_with = "bodies")]
    mesh: Option<PathBuf>,
    /// Scene: a body sequence (.toml/.json); default: built-in seeded people.
    #[arg(long)]
    bodies: Option<PathBuf>,
    /// People in the built-in sequence.
    #[arg(long, default_value_t = 3)]
    people: usize,
    /// Device frames each sequence frame is held for.
    #[arg(long, default_value_t = 30)]
    hold: usize,
    /// Anny model file.
    #[arg(long, default_value = scantag::body::DEFAULT_MODEL_PATH)]
    model: PathBuf,
    /// Seed (scene and noise).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Built-in people: the people of --seed in poses drawn from this seed
    /// (an enrolment recording of the same people).
    #[arg(long)]
    pose_seed: Option<u64>,
    /// Depth noise coefficient k in σ = k z² (1/m).
    #[arg(long, default_value_t = 0.0015)]
    noise_k: f64,
    /// Returns vanish below this incidence cosine.
    #[arg(long, default_value_t = 0.12)]
    grazing_cos: f64,
    /// Probability of a flying pixel at a silhouette edge.
    #[arg(long, default_value_t = 0.3)]
    flying: f64,
    /// Maximum range, metres.
    #[arg(long, default_value_t = 6.0)]
    max_range: f64,
    /// Hardware-synchronised capture: frame k is stamped k/fps exactly, as
    /// the sensors of a booth sharing one trigger are (so recordings of
    /// several simulated sensors fuse on `time_base = "device"`).
    #[arg(long)]
    sync: bool,
    /// Stop after this many frames (then linger 1 s and exit).
    #[arg(long)]
    frames: Option<u64>,
    /// Fault: probability of flipping each sent byte.
    #[arg(long, default_value_t = 0.0)]
    flip_rate: f64,
    /// Fault: probability of dropping each sent byte.
    #[arg(long, default_value_t = 0.0)]
    drop_rate: f64,
    /// Fault: cut every Nth frame in half.
    #[arg(long)]
    truncate_every: Option<u64>,
    /// Fault: stall for --stall-ms after every Nth frame.
    #[arg(long)]
    stall_every: Option<u64>,
    /// Stall length, ms.
    #[arg(long, default_value_t = 1500)]
    stall_ms: u64,
    /// Fault: disconnect after every Nth frame, come back after --down-ms (needs --link).
    #[arg(long, requires = "link")]
    disconnect_every: Option<u64>,
    /// Time the device stays gone, ms.
    #[arg(long, default_value_t = 500)]
    down_ms: u64,
    /// Write the frames' ground truth as JSON lines to this file as well.
    #[arg(long)]
    truth_log: Option<PathBuf>,
}

/// The device end of the link, plus the slave kept open so the pty lives.
struct Link {
    port: Box<dyn SerialPort>,
    _slave: Option<TTYPort>,
}

fn open_link(a: &Args) -> anyhow::Result<(Link, String)> {
    if let Some(dev) = &a.device {
        let port = serialport::new(dev.to_string_lossy(), 921_600)
            .timeout(Duration::from_millis(5))
            .open()
            .with_context(|| format!("opening {}", dev.display()))?;
        return Ok((Link { port, _slave: None }, dev.display().to_string()));
    }
    let (mut master, slave) = TTYPort::pair().context("opening a pty pair")?;
    master.set_timeout(Duration::from_millis(5))?;
    let name = slave.name().unwrap_or_default();
    let shown = match &a.link {
        Some(l) => {
            let tmp = l.with_extension("tmp-link");
            let _ = std::fs::remove_file(&tmp);
            std::os::unix::fs::symlink(&name, &tmp).context("creating --link")?;
            std::fs::rename(&tmp, l).context("placing --link")?;
            l.display().to_string()
        }
        None => name,
    };
    Ok((
        Link {
            port: Box::new(master),
            _slave: Some(slave),
        },
        shown,
    ))
}

struct Faults<'a> {
    a: &'a Args,
    rng: rand_chacha::ChaCha8Rng,
}

impl Faults<'_> {
    fn apply(&mut self, mut bytes: Vec<u8>, frame_no: u64) -> Vec<u8> {
        if let Some(n) = self.a.truncate_every {
            if n > 0 && frame_no % n == n - 1 {
                let half = bytes.len() / 2;
                bytes.truncate(half);
                bytes.push(0);
            }
        }
        if self.a.flip_rate > 0.0 || self.a.drop_rate > 0.0 {
            let mut out = Vec::with_capacity(bytes.len());
            for b in bytes {
                if self.rng.random::<f64>() < self.a.drop_rate {
                    continue;
                }
                let b = if self.rng.random::<f64>() < self.a.flip_rate {
                    b ^ (1 << self.rng.random_range(0..8))
                } else {
                    b
                };
                out.push(b);
            }
            return out;
        }
        bytes
    }
}

fn send(link: &mut Link, bytes: &[u8], link_bps: u64) -> std::io::Result<()> {
    let t = Instant::now();
    let mut off = 0;
    while off < bytes.len() {
        match link.port.write(&bytes[off..]) {
            Ok(n) => off += n,
            Err(e) if e.kind() == std::io::ErrorKind::TimedOut => {
                // The host is not reading: keep trying for a while, then give up on this frame.
                if t.elapsed() > Duration::from_millis(500) {
                    return Err(e);
                }
            }
            Err(e) => return Err(e),
        }
    }
    if link_bps > 0 {
        let wire = Duration::from_secs_f64(bytes.len() as f64 * 10.0 / link_bps as f64);
        if let Some(rest) = wire.checked_sub(t.elapsed()) {
            std::thread::sleep(rest);
        }
    }
    Ok(())
}

fn run(a: Args) -> anyhow::Result<()> {
    anyhow::ensure!(
        a.eye.len() == 3 && a.target.len() == 3,
        "--eye and --target take x,y,z"
    );
    let cam = Camera::look_at(
        a.width,
        a.height,
        a.hfov,
        [a.eye[0], a.eye[1], a.eye[2]],
        [a.target[0], a.target[1], a.target[2]],
    );
    let scene = scene::Scene::open(
        a.mesh.as_deref(),
        a.bodies.as_deref(),
        &a.model,
        a.seed,
        a.pose_seed,
        a.people,
        a.hold,
    )?;
    let noise = Noise {
        noise_k: a.noise_k,
        grazing_cos: a.grazing_cos,
        min_range_m: 0.2,
        max_range_m: a.max_range,
        flying_p: a.flying,
    };
    let scale_m = DEPTH_SCALE_M;
    let info = SensorInfo {
        model: "scantag-fwsim".into(),
        firmware: env!("CARGO_PKG_VERSION").into(),
        width: a.width as u16,
        height: a.height as u16,
        fx: cam.fx as f32,
        fy: cam.fy as f32,
        cx: cam.cx as f32,
        cy: cam.cy as f32,
        depth_scale_m: scale_m as f32,
        max_rate_hz: a.max_fps as f32,
    };
    let (mut link, shown) = open_link(&a)?;
    println!("PORT {shown}");
    std::io::stdout().flush()?;
    let mut truth_log = match &a.truth_log {
        Some(p) => Some(std::io::BufWriter::new(std::fs::File::create(p)?)),
        None => None,
    };
    let mut faults = Faults {
        a: &a,
        rng: rand_chacha::ChaCha8Rng::seed_from_u64(a.seed ^ 0xfa17),
    };
    let mut decoder = Decoder::default();
    let mut buf = [0u8; 4096];
    let (mut streaming, mut fps) = (false, a.fps);
    // HELLO opens a session; START and SET_RATE are refused before it.
    let mut greeted = false;
    let mut seq: u64 = 0;
    // The device clock: µs since the device started. A frame's stamp is its
    // scheduled capture instant, so it never goes back (not when the rate
    // rises, not after a reconnect) and it moves on during a stall.
    let booted = Instant::now();
    let mut next_at = Instant::now();
    let (mut frames_sent, mut frames_dropped) = (0u32, 0u32);
    let mut status_at = Instant::now();
    let cam_rows: Vec<f64> = (0..4)
        .flat_map(|r| (0..4).map(move |c| (r, c)))
        .map(|(r, c)| cam.camera_from_world[(r, c)])
        .collect();
    loop {
        // Commands from the host; anything that is not a well-formed
        // command is answered with a NACK naming why.
        let mut cmds = Vec::new();
        match link.port.read(&mut buf) {
            Ok(n) if n > 0 => decoder.push(&buf[..n], |d| cmds.push(d)),
            _ => {}
        }
        for d in cmds {
            let c = match d {
                Decoded::Frame(f) => f,
                Decoded::Unknown(t) => {
                    let nack = Frame::Nack(t, format!("unknown command type 0x{t:02x}"));
                    let _ = send(&mut link, &encode(&nack), a.link_bps);
                    continue;
                }
                Decoded::Bad(e) => {
                    let nack = Frame::Nack(NACK_UNREADABLE, format!("unreadable frame: {e}"));
                    let _ = send(&mut link, &encode(&nack), a.link_bps);
                    continue;
                }
            };
            let reply = match c {
                Frame::Hello(v) if v == PROTOCOL_VERSION => {
                    greeted = true;
                    Frame::Info(info.clone())
                }
                Frame::Hello(v) => Frame::Nack(code::HELLO, format!("protocol {v} unsupported")),
                Frame::Start | Frame::SetRate(_) if !greeted => {
                    Frame::Nack(c.code(), "send HELLO first".into())
                }
                Frame::Start => {
                    streaming = true;
                    next_at = Instant::now();
                    status_at = Instant::now();
                    Frame::Ack(code::START)
                }
                Frame::Stop => {
                    streaming = false;
                    Frame::Ack(code::STOP)
                }
                Frame::SetRate(hz) if hz > 0.0 && (hz as f64) <= a.max_fps => {
                    fps = hz as f64;
                    Frame::Ack(code::SET_RATE)
                }
                Frame::SetRate(hz) => Frame::Nack(
                    code::SET_RATE,
                    format!("rate {hz} outside (0, {}]", a.max_fps),
                ),
                other => Frame::Nack(other.code(), "not a command".into()),
            };
            let _ = send(&mut link, &encode(&reply), a.link_bps);
        }
        if streaming && status_at.elapsed() >= STATUS_PERIOD {
            status_at += STATUS_PERIOD;
            let status = Frame::Status {
                temperature_c: 35.0 + 0.001 * (booted.elapsed().as_secs_f32()).min(5000.0),
                frames_sent,
                frames_dropped,
            };
            let _ = send(&mut link, &encode(&status), a.link_bps);
        }
        if !streaming || Instant::now() < next_at {
            continue;
        }
        let captured_at = next_at;
        next_at += Duration::from_secs_f64(1.0 / fps);
        let (mesh, mut truth) = scene.at(seq)?;
        let (depth, cosine) = ray_cast(&mesh, &cam);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(
            a.seed.wrapping_mul(0x9E37_79B9).wrapping_add(seq),
        );
        let img = DepthImage {
            seq: seq as u32,
            device_time_us: if a.sync {
                (seq as f64 * 1e6 / fps).round() as u64
            } else {
                captured_at.saturating_duration_since(booted).as_micros() as u64
            },
            width: a.width as u16,
            height: a.height as u16,
            depth: sensor_depth(&depth, &cosine, &cam, &noise, scale_m, &mut rng),
        };
        truth["seq"] = seq.into();
        truth["camera_from_world"] = cam_rows.clone().into();
        let truth_text = truth.to_string();
        if let Some(w) = truth_log.as_mut() {
            writeln!(w, "{truth_text}")?;
        }
        let mut bytes = encode(&Frame::GroundTruth(seq as u32, truth_text));
        bytes.extend(encode(&Frame::Depth(img)));
        let bytes = faults.apply(bytes, seq);
        match send(&mut link, &bytes, a.link_bps) {
            Ok(()) => frames_sent = frames_sent.wrapping_add(1),
            Err(e) => {
                frames_dropped = frames_dropped.wrapping_add(1);
                tracing::warn!(error = %e, seq, "frame not sent");
            }
        }
        seq += 1;
        if let Some(n) = a.stall_every {
            if n > 0 && seq.is_multiple_of(n) {
                std::thread::sleep(Duration::from_millis(a.stall_ms));
                next_at = Instant::now();
                let error = Frame::Error(
                    ERROR_STALL,
                    format!("capture stalled for {} ms", a.stall_ms),
                );
                let _ = send(&mut link, &encode(&error), a.link_bps);
            }
        }
        if let Some(n) = a.disconnect_every {
            if n > 0 && seq.is_multiple_of(n) {
                drop(link);
                std::thread::sleep(Duration::from_millis(a.down_ms));
                let (l, _) = open_link(&a)?;
                link = l;
                decoder = Decoder::default();
                streaming = false;
            }
        }
        if a.frames.is_some_and(|n| seq >= n) {
            if let Some(w) = truth_log.as_mut() {
                w.flush()?;
            }
            std::thread::sleep(Duration::from_secs(1));
            return Ok(());
        }
    }
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "warn".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    match run(Args::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("firmware-sim: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
