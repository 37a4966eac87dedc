//! `mbns bench peak`: the CPU's multiply-add limit per instruction path, measured with
//! register-only loops of independent accumulators (no loads), so that kernel figures can be
//! given as a fraction of what the machine can do.

use std::time::Instant;

use serde::Serialize;

/// One instruction path of the peak loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum PeakPath {
    /// `vfmadd231ps ymm`: 16 FLOPs per instruction.
    F32Avx2,
    /// `vfmadd231ps zmm`: 32 FLOPs.
    F32Avx512,
    /// `vdpbf16ps zmm` (AVX512-BF16): 64 FLOPs (16 lanes × 2 bf16 products, each added).
    Bf16Avx512,
    /// `tdpbf16ps` (AMX-BF16): 16 × 16 × 32 multiply-adds, 16 384 FLOPs.
    Bf16Amx,
}

impl PeakPath {
    /// All paths, narrowest first.
    pub const ALL: [PeakPath; 4] = [Self::F32Avx2, Self::F32Avx512, Self::Bf16Avx512, Self::Bf16Amx];

    /// Name in bench output.
    pub fn name(self) -> &'static str {
        match self {
            Self::F32Avx2 => "f32_avx2",
            Self::F32Avx512 => "f32_avx512",
            Self::Bf16Avx512 => "bf16_avx512",
            Self::Bf16Amx => "bf16_amx",
        }
    }

    /// Whether this CPU (and, for AMX, the OS) runs it.
    pub fn available(self) -> bool {
        #[cfg(target_arch = "x86_64")]
        {
            use std::arch::is_x86_feature_detected as has;
            match self {
                Self::F32Avx2 => has!("avx2") && has!("fma"),
                Self::F32Avx512 => has!("avx512f"),
                Self::Bf16Avx512 => has!("avx512f") && has!("avx512bf16"),
                Self::Bf16Amx => crate::model::kernels::amx::available(),
            }
        }
        #[cfg(not(target_arch = "x86_64"))]
        false
    }

    /// FLOPs of one instruction.
    fn flops_per_insn(self) -> f64 {
        match self {
            Self::F32Avx2 => 16.0,
            Self::F32Avx512 => 32.0,
            Self::Bf16Avx512 => 64.0,
            Self::Bf16Amx => 16384.0,
        }
    }

    /// Instructions per loop iteration of [`run`].
    fn insns_per_iter(self) -> u64 {
        match self {
            Self::Bf16Amx => 4,
            _ => 12,
        }
    }
}

/// Runs `iters` iterations of the path's loop on the calling thread.
///
/// # Safety
/// `path.available()` must be true.
#[cfg(target_arch = "x86_64")]
unsafe fn run(path: PeakPath, iters: u64) {
    use std::arch::asm;
    // Twelve independent accumulators cover the FMA latency (4 cycles) times two ports.
    macro_rules! fma12 {
        ($insn:literal, $r:literal) => {
            asm!(
                "2:",
                concat!($insn, " ", $r, "0, ", $r, "12, ", $r, "13"),
                concat!($insn, " ", $r, "1, ", $r, "12, ", $r, "13"),
                concat!($insn, " ", $r, "2, ", $r, "12, ", $r, "13"),
                concat!($insn, " ", $r, "3, ", $r, "12, ", $r, "13"),
                concat!($insn, " ", $r, "4, ", $r, "12, ", $r, "13"),
                concat!($insn, " ", $r, "5, ", $r, "12, ", $r, "13"),
                concat!($insn, " ", $r, "6, ", $r, "12, ", $r, "13"),
                concat!($insn, " ", $r, "7, ", $r, "12, ", $r, "13"),
                concat!($insn, " ", $r, "8, ", $r, "12, ", $r, "13"),
                concat!($insn, " ", $r, "9, ", $r, "12, ", $r, "13"),
                concat!($insn, " ", $r, "10, ", $r, "12, ", $r, "13"),
                concat!($insn, " ", $r, "11, ", $r, "12, ", $r, "13"),
                "dec {n}",
                "jnz 2b",
                n = inout(reg) iters => _,
                out("xmm0") _, out("xmm1") _, out("xmm2") _, out("xmm3") _,
                out("xmm4") _, out("xmm5") _, out("xmm6") _, out("xmm7") _,
                out("xmm8") _, out("xmm9") _, out("xmm10") _, out("xmm11") _,
                out("xmm12") _, out("xmm13") _,
                options(nostack, nomem),
            )
        };
    }
    // SAFETY (all arms): the caller checked the instruction set; the loops touch registers only
    // (AMX: a stack buffer), and the register clobbers are declared (the xmm names cover the
    // ymm/zmm registers).
    unsafe {
        match path {
            // vzeroupper: leave no dirty upper state for the SSE code after us.
            PeakPath::F32Avx2 => {
                asm!("vxorps ymm12, ymm12, ymm12", "vxorps ymm13, ymm13, ymm13", out("xmm12") _, out("xmm13") _);
                fma12!("vfmadd231ps", "ymm");
                asm!("vzeroupper");
            }
            PeakPath::F32Avx512 => {
                asm!("vpxord zmm12, zmm12, zmm12", "vpxord zmm13, zmm13, zmm13", out("xmm12") _, out("xmm13") _);
                fma12!("vfmadd231ps", "zmm");
                asm!("vzeroupper");
            }
            PeakPath::Bf16Avx512 => {
                asm!("vpxord zmm12, zmm12, zmm12", "vpxord zmm13, zmm13, zmm13", out("xmm12") _, out("xmm13") _);
                fma12!("vdpbf16ps", "zmm");
                asm!("vzeroupper");
            }
            PeakPath::Bf16Amx => {
                let cfg = crate::model::kernels::amx::TileConfig::full();
                let buf = [0u8; 1024];
                cfg.load();
                asm!(
                    "tilezero tmm0", "tilezero tmm1", "tilezero tmm2", "tilezero tmm3",
                    "tileloadd tmm4, [{p} + {s}*1]",
                    "tileloadd tmm5, [{p} + {s}*1]",
                    "tileloadd tmm6, [{p} + {s}*1]",
                    "tileloadd tmm7, [{p} + {s}*1]",
                    "2:",
                    "tdpbf16ps tmm0, tmm4, tmm6",
                    "tdpbf16ps tmm1, tmm4, tmm7",
                    "tdpbf16ps tmm2, tmm5, tmm6",
                    "tdpbf16ps tmm3, tmm5, tmm7",
                    "dec {n}",
                    "jnz 2b",
                    p = in(reg) buf.as_ptr(),
                    s = in(reg) 64usize,
                    n = inout(reg) iters => _,
                    options(nostack, readonly),
                );
                crate::model::kernels::amx::release();
            }
        }
    }
}

/// The measured limit of one path on `threads` threads running at once.
#[derive(Debug, Clone, Serialize)]
pub struct Peak {
    pub path: &'static str,
    pub threads: usize,
    /// Median over repeats of all threads' FLOPs per wall second.
    pub gflops: f64,
    /// Median over repeats of the FLOPs per on-CPU second of all threads, times the thread
    /// count: the limit with the cores to itself, which other processes' load does not lower
    /// (if the OS reports thread CPU time).
    pub gflops_per_cpu: Option<f64>,
    /// The fastest repeat, wall and per on-CPU second: the limit for fractions of peak, since
    /// other load on a shared host only ever slows a repeat (a median taken in a slow moment
    /// made a kernel look faster than the machine).
    pub gflops_best: f64,
    pub gflops_per_cpu_best: Option<f64>,
}

/// Measures `path` on `threads` threads (each running the loop for about `secs`), `repeats`
/// times; `None` if the CPU lacks it.
pub fn measure(path: PeakPath, threads: usize, secs: f64, repeats: usize) -> Option<Peak> {
    #[cfg(target_arch = "x86_64")]
    {
        if !path.available() || threads == 0 {
            return None;
        }
        // Calibrate the iteration count on one thread.
        let mut iters = 1u64 << 12;
        loop {
            let t = Instant::now();
            // SAFETY: availability checked above.
            unsafe { run(path, iters) };
            let dt = t.elapsed().as_secs_f64();
            if dt > 0.02 || iters > 1 << 40 {
                iters = ((iters as f64) * secs / dt).max(1.0) as u64;
                break;
            }
            iters *= 4;
        }
        let flops = iters as f64 * path.insns_per_iter() as f64 * path.flops_per_insn() * threads as f64;
        let (mut rates, mut cpu_rates) = (vec![], vec![]);
        for _ in 0..repeats.max(1) {
            let barrier = std::sync::Barrier::new(threads + 1);
            let cpu_ns = std::sync::atomic::AtomicU64::new(0);
            let cpu_ok = std::sync::atomic::AtomicBool::new(true);
            let t = std::thread::scope(|s| {
                for _ in 0..threads {
                    s.spawn(|| {
                        barrier.wait();
                        let c0 = super::harness::thread_cpu_ns();
                        // SAFETY: as above.
                        unsafe { run(path, iters) };
                        match c0.zip(super::harness::thread_cpu_ns()) {
                            Some((a, b)) => {
                                cpu_ns.fetch_add(b - a, std::sync::atomic::Ordering::Relaxed);
                            }
                            None => cpu_ok.store(false, std::sync::atomic::Ordering::Relaxed),
                        }
                    });
                }
                barrier.wait();
                // The scope joins every thread before returning.
                Instant::now()
            });
            rates.push(flops / t.elapsed().as_secs_f64() / 1e9);
            let cpu = cpu_ns.into_inner() as f64 * 1e-9 / threads as f64;
            if cpu_ok.into_inner() && cpu > 0.0 {
                cpu_rates.push(flops / cpu / 1e9);
            }
        }
        let med = |v: &mut Vec<f64>| {
            v.sort_by(f64::total_cmp);
            v.get(v.len() / 2).copied()
        };
        let all_cpu = cpu_rates.len() == repeats.max(1);
        let best = |v: &[f64]| v.iter().copied().fold(f64::NAN, f64::max);
        Some(Peak {
            path: path.name(),
            threads,
            gflops_best: best(&rates),
            gflops_per_cpu_best: all_cpu.then(|| best(&cpu_rates)),
            gflops: med(&mut rates).unwrap_or(f64::NAN),
            gflops_per_cpu: if all_cpu { med(&mut cpu_rates) } else { None },
        })
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = (path, threads, secs, repeats);
        None
    }
}
