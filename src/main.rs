//! The `scantag` binary: set up logging, parse the command line, run it,
//! print the error chain once on failure.

use std::process::ExitCode;

use clap::Parser;
use tracing_subscriber::EnvFilter;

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
    let filter = match &cli.log {
        Some(f) => EnvFilter::try_new(f),
        None => EnvFilter::try_from_default_env().or_else(|_| EnvFilter::try_new("warn")),
    };
    let filter = match filter {
        Ok(f) => f,
        Err(e) => {
            eprintln!("error: bad log filter: {e}");
            return ExitCode::from(2);
        }
    };
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .init();
    match cli::run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
