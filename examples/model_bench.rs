//! Quick timing of the model kernels: `cargo run --release --example model_bench [train|rollout]`.
use mbns::model::{TrainConfig, bench};

fn main() {
    let what = std::env::args().nth(1).unwrap_or_else(|| "all".into());
    let cfg = TrainConfig::default();
    if what == "all" || what == "train" {
        let b = bench::train_step(22, 20, &cfg, 60);
        println!("{}", serde_json::to_string(&b).unwrap());
    }
    if what == "all" || what == "rollout" {
        let b = bench::rollout_bench(22, 20, &cfg, 200, 100, 10);
        println!("{}", serde_json::to_string(&b).unwrap());
    }
}
