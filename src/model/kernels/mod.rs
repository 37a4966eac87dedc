//! Matmul kernels of the ensemble, chosen at run time for the CPU they run on (the peak
//! they are measured against is `mbns bench peak`, in `cli/bench/peak.rs`).

pub mod amx;
pub mod bf16;
#[cfg(target_arch = "x86_64")]
mod pack_avx512;
