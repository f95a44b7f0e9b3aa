//! `scantag record`, `scantag inspect`, `scantag replay`.

use std::io::Write;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use clap::Args;

use scantag::pipeline::open_source;
use scantag::recording::{inspect, RecordingWriter, ReplaySource, SensorMeta, IDENTITY};
use scantag::sensor::{Source, SourceSpec};

/// `scantag record`.
#[derive(Debug, Args)]
pub struct RecordArgs {
    /// Source URL: serial:///dev/ttyX?baud=..&id=.. (or a recording to re-record).
    #[arg(long)]
    pub source: String,
    /// Output .mcap file.
    #[arg(long)]
    pub out: PathBuf,
    /// Stop after this many frames.
    #[arg(long, conflicts_with = "seconds")]
    pub frames: Option<u64>,
    /// Stop after this many seconds.
    #[arg(long)]
    pub seconds: Option<f64>,
    /// World ← sensor extrinsic, 16 comma-separated numbers, row-major (default identity).
    #[arg(long, allow_hyphen_values = true)]
    pub extrinsic: Option<String>,
}

pub fn run_record(a: RecordArgs) -> anyhow::Result<()> {
    if a.frames.is_none() && a.seconds.is_none() {
        bail!("give --frames N or --seconds S");
    }
    let extrinsic: [f64; 16] = match &a.extrinsic {
        Some(s) => {
            let v: Vec<f64> = s
                .split(',')
                .map(|t| t.trim().parse::<f64>())
                .collect::<Result<_, _>>()
                .context("--extrinsic")?;
            v.try_into().map_err(|v: Vec<f64>| {
                anyhow::anyhow!("--extrinsic takes 16 numbers, got {}", v.len())
            })?
        }
        None => IDENTITY,
    };
    let spec: SourceSpec = a.source.parse()?;
    let mut src = open_source(&spec).with_context(|| format!("opening {}", a.source))?;
    let mut rec = RecordingWriter::create(&a.out)?;
    let t0 = Instant::now();
    let limit = a.seconds.map(Duration::from_secs_f64);
    let mut declared = std::collections::HashSet::new();
    let mut n = 0u64;
    let bar = indicatif::ProgressBar::new(a.frames.unwrap_or(0));
    while a.frames.is_none_or(|f| n < f) && limit.is_none_or(|l| t0.elapsed() < l) {
        let Some(f) = src.next_frame()? else { break };
        if declared.insert(f.sensor.clone()) {
            rec.add_sensor(SensorMeta {
                id: f.sensor.clone(),
                extrinsic,
                intrinsics: f.intrinsics,
            })?;
        }
        rec.write_frame(&f)?;
        n += 1;
        bar.inc(1);
    }
    bar.finish_and_clear();
    rec.finish()?;
    let stats = src.stats();
    eprintln!(
        "recorded {n} frames to {} in {:.1} s; source: {:?}",
        a.out.display(),
        t0.elapsed().as_secs_f64(),
        stats
    );
    println!(
        "{}",
        serde_json::json!({"out": a.out, "frames": n, "source_stats": stats})
    );
    Ok(())
}

/// `scantag inspect`.
#[derive(Debug, Args)]
pub struct InspectArgs {
    /// A .mcap recording.
    pub input: PathBuf,
}

pub fn run_inspect(a: InspectArgs) -> anyhow::Result<()> {
    let info = inspect(&a.input)?;
    println!("{}", serde_json::to_string_pretty(&info)?);
    match &info.damage {
        Some(d) if info.data_lost => anyhow::bail!("{}: {d}", a.input.display()),
        Some(d) => eprintln!("warning: {}: {d}", a.input.display()),
        None => {}
    }
    Ok(())
}

/// `scantag replay`.
#[derive(Debug, Args)]
pub struct ReplayArgs {
    /// A .mcap recording.
    pub input: PathBuf,
    /// Pace frames at their recorded times (default: as fast as possible).
    #[arg(long)]
    pub realtime: bool,
}

pub fn run_replay(a: ReplayArgs) -> anyhow::Result<()> {
    let mut src = ReplaySource::open(&a.input, a.realtime)?;
    let out = std::io::stdout();
    let mut out = out.lock();
    let mut n = 0u64;
    loop {
        match src.next_frame() {
            Ok(Some(f)) => {
                n += 1;
                let line = serde_json::json!({"sensor": f.sensor, "seq": f.seq, "stamp_ns": f.stamp_ns, "points": f.cloud.len(), "truth": f.ground_truth.is_some()});
                match writeln!(out, "{line}") {
                    Ok(()) => {}
                    // A closed pipe (`| head`) is the reader saying it has enough.
                    Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => return Ok(()),
                    Err(e) => return Err(e.into()),
                }
            }
            Ok(None) => break,
            Err(e) => {
                out.flush()?;
                return Err(anyhow::Error::new(e).context(format!("replayed {n} frames, then")));
            }
        }
    }
    eprintln!("replayed {n} frames from {}", a.input.display());
    Ok(())
}
