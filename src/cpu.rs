//! What the CPU can do: its model, the vector extensions libtorch's kernels use, and
//! whether it computes bfloat16 natively (benchmarks print this, and bf16 inference
//! falls back to f32 where libtorch would take a scalar path), and the process setup
//! every entry point makes first: subnormal floats flushed, and libtorch's OpenMP
//! threads waiting so that two grtp processes on the same cores do not starve each
//! other.

use std::fmt;
#[cfg(unix)]
use std::os::unix::process::CommandExt;

/// Iterations libgomp's waiting threads spin before they sleep, where the user has set
/// no wait policy (libgomp's own default is 300 000), by CPU vendor: what kept a process
/// alone as fast as libgomp's default and gave two processes on the same two cores the
/// largest share of their idle speed each (`docs/experiments.md`, 2026-12-17 and
/// 2026-12-18 night). Intel Xeon: 10 000 (44–48 %, default 6–7 %). AMD EPYC: 300 (a GAN
/// epoch 53 %, a predictor epoch 46 %; 10 000 kept 21 % and 12 % there).
pub fn gomp_spin_count(vendor: &str) -> u32 {
    match vendor {
        "AuthenticAMD" => 300,
        _ => 10_000,
    }
}

/// Sets up how this process computes; call it first in `main`, before any tensor
/// operation:
/// - subnormal floats are flushed to zero (as `torch.set_flush_denormal(True)` does) on
///   this thread and on the threads it starts later, libtorch's OpenMP pool among them.
///   Tiny mixture responsibilities made the MDN's gradient products subnormal, and the
///   CPU computes those many times slower: the CKLD fit ran 2.6 times faster flushed.
/// - freed memory is kept for reuse (glibc's mmap threshold 64 MiB, trim threshold
///   256 MiB) instead of being returned to the system and faulted in again for the
///   next tensor of the same size: the CKLD fit ran 10–25 % faster, for about 10 MB
///   more peak memory.
/// - on Unix, the program runs again with `GOMP_SPINCOUNT` set to [`gomp_spin_count`] unless
///   the environment already sets it or `OMP_WAIT_POLICY`. libgomp reads these once,
///   when it is loaded with libtorch, before `main` runs, so setting them later has no
///   effect. When the restart fails the program goes on with libgomp's default.
pub fn configure_process() {
    flush_subnormals();
    keep_freed_memory();
    #[cfg(unix)]
    restart_with_spin_limit();
}

/// Runs this program again with `GOMP_SPINCOUNT` (see [`configure_process`]).
#[cfg(unix)]
fn restart_with_spin_limit() {
    if std::env::var_os("GOMP_SPINCOUNT").is_some() || std::env::var_os("OMP_WAIT_POLICY").is_some()
    {
        return;
    }
    let Ok(exe) = std::env::current_exe() else {
        return;
    };
    let mut args = std::env::args_os();
    let arg0 = args.next().unwrap_or_else(|| exe.clone().into_os_string());
    // `exec` only returns on failure. The program name stays as typed (usage lines).
    let _ = std::process::Command::new(exe)
        .arg0(arg0)
        .args(args)
        .env(
            "GOMP_SPINCOUNT",
            gomp_spin_count(&Cpu::this().vendor).to_string(),
        )
        .exec();
}

/// The CPU this process runs on, as Linux reports it (`/proc/cpuinfo`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Cpu {
    /// Vendor, e.g. "GenuineIntel" or "AuthenticAMD" ("unknown" where not reported).
    pub vendor: String,
    /// Model name, e.g. "Intel(R) Xeon(R) Platinum 8481C CPU @ 2.70GHz".
    pub model: String,
    /// The extensions of [`LISTED`] it has, in that order.
    pub isa: Vec<&'static str>,
    /// Logical CPUs this process may use.
    pub threads: usize,
}

/// Extensions worth naming for libtorch's CPU kernels (as `/proc/cpuinfo` spells them).
const LISTED: [&str; 6] = [
    "avx2",
    "fma",
    "avx512f",
    "avx512_vnni",
    "avx512_bf16",
    "amx_bf16",
];

/// Sets the flush-to-zero and denormals-are-zero bits of this thread's SSE control
/// register; threads it starts later inherit them, libtorch's OpenMP workers among them
/// when this thread has not run a parallel operation yet. [`configure_process`] calls
/// it; code that runs grtp's library on its own threads (tests, for one) can call it
/// first on each. Nothing on other architectures.
pub fn flush_subnormals() {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: reading and writing MXCSR only changes how this thread rounds subnormal
    // floats. The intrinsics are deprecated for code that expects the compiler to keep
    // floating-point state in order around them; nothing has computed anything yet here.
    #[allow(deprecated)]
    unsafe {
        use std::arch::x86_64::{_mm_getcsr, _mm_setcsr};
        const FLUSH_TO_ZERO: u32 = 0x8000;
        const DENORMALS_ARE_ZERO: u32 = 0x0040;
        _mm_setcsr(_mm_getcsr() | FLUSH_TO_ZERO | DENORMALS_ARE_ZERO);
    }
}

/// Raises glibc's thresholds for returning freed memory to the system (see
/// [`configure_process`]); nothing elsewhere.
fn keep_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only changes the allocator's thresholds.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 64 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 256 << 20);
    }
}

impl Cpu {
    /// This machine's CPU (model "unknown" and no extensions where `/proc/cpuinfo`
    /// cannot be read).
    pub fn this() -> Cpu {
        let info = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
        Cpu::parse(&info)
    }

    fn parse(info: &str) -> Cpu {
        let field = |key: &str| {
            info.lines()
                .find(|l| l.split(':').next().is_some_and(|k| k.trim() == key))
                .and_then(|l| l.split_once(':'))
                .map(|(_, v)| v.trim().to_string())
        };
        let flags = field("flags").unwrap_or_default();
        let has: Vec<&str> = flags.split_whitespace().collect();
        Cpu {
            vendor: field("vendor_id").unwrap_or_else(|| "unknown".into()),
            model: field("model name").unwrap_or_else(|| "unknown".into()),
            isa: LISTED.into_iter().filter(|f| has.contains(f)).collect(),
            threads: std::thread::available_parallelism().map_or(1, |n| n.get()),
        }
    }

    /// Whether bfloat16 matrix products run natively (AMX or AVX-512-BF16); without
    /// either, libtorch computes them with a scalar loop many times slower than f32.
    pub fn native_bf16(&self) -> bool {
        self.isa.contains(&"amx_bf16") || self.isa.contains(&"avx512_bf16")
    }
}

impl fmt::Display for Cpu {
    fn fmt(&self, f: &mut fmt::Formatter) -> fmt::Result {
        write!(
            f,
            "{}, {} threads, {}",
            self.model,
            self.threads,
            if self.isa.is_empty() {
                "no AVX2".to_string()
            } else {
                self.isa.join(" ")
            }
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_model_and_extensions() {
        let info = "processor\t: 0\nvendor_id\t: AuthenticAMD\nmodel name\t: AMD EPYC 7B13\n\
                    flags\t\t: fpu sse avx2 fma bmi2\n";
        let cpu = Cpu::parse(info);
        assert_eq!(cpu.model, "AMD EPYC 7B13");
        assert_eq!(gomp_spin_count(&cpu.vendor), 300);
        assert_eq!(cpu.isa, vec!["avx2", "fma"]);
        assert!(!cpu.native_bf16());
        let amx = Cpu::parse("flags : avx2 avx512f amx_bf16 amx_tile\n");
        assert!(amx.native_bf16());
        assert_eq!(Cpu::parse("").model, "unknown");
        assert_eq!(gomp_spin_count(&Cpu::parse("").vendor), 10_000);
        assert_eq!(gomp_spin_count("GenuineIntel"), 10_000);
    }
}
