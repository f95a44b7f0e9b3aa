//! Which matrix kernels tract's plans use: on AMD CPUs its FMA (AVX2)
//! kernels rather than its AVX-512 ones, unless the user chose.
//!
//! Measured on the AMD EPYC VM of sessions 25–27 (Zen 4, AVX-512 on a
//! 256-bit datapath), the shipped encoder at N = 1024 on one core, three
//! alternated rounds beside onnxruntime (BENCHMARKS.md, "Encoder: tract
//! vs onnxruntime"): tract's default choice there, `avx512_mmm_f32_64x3`,
//! took 1.28–1.30 ms a cloud and 10.0–10.4 ms a batch of 8; without the
//! AVX-512 kernels 1.07–1.08 and 8.5–8.7 ms (onnxruntime 1.32–1.34 and
//! 9.4–9.7). On the Xeon of sessions 17–24 the AVX-512 kernels ran the
//! shipped default in 0.88 / 0.94 of onnxruntime's time (session 22), so
//! Intel keeps tract's choice.
//!
//! tract reads its instruction set once per process (`TRACT_CPU_ISA`
//! edits it): [`choose_matmul_kernels`] runs before every plan is
//! optimised and does nothing if the environment already names
//! `TRACT_CPU_ISA`, so a user's setting always wins
//! (`TRACT_CPU_ISA=+avx512f` restores the AVX-512 kernels on AMD).

use std::sync::Once;

/// Drops tract's AVX-512 matrix kernels on AMD CPUs (see the module
/// comment); once per process, before tract first reads its ISA.
pub(crate) fn choose_matmul_kernels() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        if std::env::var_os("TRACT_CPU_ISA").is_some() || !is_amd() {
            return;
        }
        tract_nnef::tract_core::tract_linalg::knobs::TRACT_CPU_ISA.set(Some("-avx512f".into()));
        tracing::debug!("AMD CPU: tract's AVX-512 matrix kernels off (TRACT_CPU_ISA=-avx512f)");
    });
}

/// Whether the CPU is AMD's (x86_64 Linux: `/proc/cpuinfo`'s vendor).
fn is_amd() -> bool {
    cfg!(target_arch = "x86_64")
        && std::fs::read_to_string("/proc/cpuinfo").is_ok_and(|s| names_amd(&s))
}

/// Whether a `/proc/cpuinfo` text names AMD as the vendor.
fn names_amd(cpuinfo: &str) -> bool {
    cpuinfo
        .lines()
        .find(|l| l.starts_with("vendor_id"))
        .is_some_and(|l| l.contains("AuthenticAMD"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_the_vendor_line() {
        assert!(names_amd(
            "processor\t: 0\nvendor_id\t: AuthenticAMD\ncpu family\t: 25\n"
        ));
        assert!(!names_amd("processor\t: 0\nvendor_id\t: GenuineIntel\n"));
        assert!(!names_amd("model name\t: AuthenticAMD lookalike\n"));
        assert!(!names_amd(""));
    }

    /// After the choice tract's ISA knob says what the machine and the
    /// environment call for: `-avx512f` on AMD with no `TRACT_CPU_ISA` set,
    /// else whatever the environment says (nothing, on Intel).
    #[test]
    fn the_knob_follows_the_vendor_unless_the_user_set_it() {
        choose_matmul_kernels();
        let knob = tract_nnef::tract_core::tract_linalg::knobs::TRACT_CPU_ISA.get();
        match std::env::var("TRACT_CPU_ISA") {
            Ok(user) => assert_eq!(knob.as_deref(), Some(user.as_str())),
            Err(_) if is_amd() => assert_eq!(knob.as_deref(), Some("-avx512f")),
            Err(_) => assert_eq!(knob, None),
        }
    }
}
