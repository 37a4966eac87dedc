//! Matmul kernels of the ensemble, chosen at run time for the CPU they run on, and the
//! peak-throughput microbenchmark they are measured against.

pub mod amx;
pub mod bf16;
pub mod peak;
