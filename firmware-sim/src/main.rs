//! Simulated depth-sensor firmware. Placeholder until issue #5 lands the
//! serial protocol and the ray-casting renderer; it refuses to pretend.

use std::process::ExitCode;

fn main() -> ExitCode {
    eprintln!("firmware-sim: the serial protocol is not implemented yet (issue #5)");
    ExitCode::from(2)
}
