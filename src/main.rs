//! The `scantag` binary: set up logging, parse the command line, run it,
//! print the error chain once on failure.

use std::process::ExitCode;

use clap::Parser;
use tracing_subscriber::filter::Targets;
use tracing_subscriber::layer::SubscriberExt;
use tracing_subscriber::util::SubscriberInitExt;

mod cli;

/// mimalloc instead of glibc's malloc: glibc returns the encoder's per-run
/// activations (up to 2 MB a layer, `model::POINTS_PER_RUN` × 256 floats)
/// to the kernel and page-faults them back in on every frame; mimalloc
/// keeps them. Measured on the encoder bench, one core: single-cloud
/// latency −19 %, batch of 8 −12 % (BENCHMARKS.md, "A row-wise max-pool
/// and mimalloc"). The benches set the same allocator. Off in the board
/// build (`--no-default-features`): it costs resident memory.
#[cfg(feature = "mimalloc")]
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// `scantag inspect X | head`: when the reader of stdout has gone,
/// `println!` panics ("failed printing to stdout: Broken pipe"). Exit the
/// way a Unix tool killed by SIGPIPE does (status 128 + 13), without the
/// panic message; every other panic keeps the default report.
fn quiet_on_broken_stdout() {
    let default = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        let p = info.payload();
        let msg = p
            .downcast_ref::<String>()
            .map(String::as_str)
            .or_else(|| p.downcast_ref::<&str>().copied())
            .unwrap_or("");
        if msg.starts_with("failed printing to stdout") && msg.contains("Broken pipe") {
            std::process::exit(141);
        }
        default(info);
    }));
}

fn main() -> ExitCode {
    quiet_on_broken_stdout();
    let cli = cli::Cli::parse();
    // `Targets`, not `EnvFilter`: the same `level` / `target=level` lists
    // that `RUST_LOG` takes in practice, without the regex engine that
    // `EnvFilter`'s span-field directives link in (board-build weight,
    // #16 item 7).
    let filter = match &cli.log {
        Some(f) => match f.parse::<Targets>() {
            Ok(t) => t,
            Err(e) => {
                eprintln!("error: bad log filter {f:?} (--log): {e}");
                return ExitCode::from(2);
            }
        },
        None => log_filter_from_env(),
    };
    tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .finish()
        .with(filter)
        .init();
    match cli::run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

/// `RUST_LOG` when it is set and parses, else `warn`. A bad value is
/// reported once and ignored, so a stray variable does not stop a run.
fn log_filter_from_env() -> Targets {
    let warn = || Targets::new().with_default(tracing::Level::WARN);
    match std::env::var("RUST_LOG") {
        Ok(v) if !v.trim().is_empty() => v.parse().unwrap_or_else(|e| {
            eprintln!("warning: ignoring RUST_LOG={v:?}: {e}");
            warn()
        }),
        _ => warn(),
    }
}
