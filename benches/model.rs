//! Criterion benchmarks of the dynamics model: one training step of the default ensemble (arm
//! dimensions) and closed-loop rollouts of 200 controllers × 100 steps on its mean.

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use mbns::model::TrainConfig;
use mbns::model::bench::{RolloutHarness, TrainHarness};

fn train_step(c: &mut Criterion) {
    let mut h = TrainHarness::new(22, 20, &TrainConfig::default());
    let mut g = c.benchmark_group("model");
    g.throughput(Throughput::Elements(h.flops() as u64));
    g.sample_size(30);
    g.bench_function("train_step_4x500x500_b512", |b| b.iter(|| h.step()));
    g.finish();
}

fn rollout(c: &mut Criterion) {
    let mut h = RolloutHarness::new(22, 20, &TrainConfig::default(), 200, 100);
    let mut g = c.benchmark_group("model");
    g.throughput(Throughput::Elements(h.policy_steps() as u64));
    g.sample_size(10);
    g.bench_function("rollout_200x100_mean", |b| {
        b.iter(|| std::hint::black_box(h.run()[0]))
    });
    g.finish();
}

criterion_group!(benches, train_step, rollout);
criterion_main!(benches);
