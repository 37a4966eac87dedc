//! Quick timing of the model kernels: `cargo run --release --example model_bench [train|rollout]`.
use mbns::model::{TrainConfig, bench};

fn main() {
    let what = std::env::args().nth(1).unwrap_or_else(|| "all".into());
    let cfg = TrainConfig::default();
    if what == "all" || what == "train" {
        let b = bench::train_step(22, 20, &cfg, 60);
        println!("{}", serde_json::to_string(&b).unwrap());
    }
    if what == "fit" {
        // A full default training on 5000 transitions of a random stable linear system (arm dims).
        use rand::RngExt;
        let (o, a, n) = (22, 20, 5000);
        let mut r = mbns::rng::rng(0);
        let m: Vec<f64> = (0..o * (o + a)).map(|_| r.random_range(-0.05..0.05)).collect();
        let mut t = mbns::data::Transitions::new(o, a);
        let mut s = vec![0.0; o];
        for i in 0..n {
            if i % 250 == 0 {
                s.iter_mut().for_each(|x| *x = r.random_range(-1.0..1.0));
            }
            let act: Vec<f64> = (0..a).map(|_| r.random_range(-1.0..1.0)).collect();
            let x: Vec<f64> = s.iter().chain(&act).copied().collect();
            let nx: Vec<f64> = (0..o)
                .map(|j| s[j] + (0..o + a).map(|k| m[j * (o + a) + k] * x[k]).sum::<f64>())
                .collect();
            t.obs.extend_from_slice(&s);
            t.act.extend_from_slice(&act);
            t.next_obs.extend_from_slice(&nx);
            t.episode.push((i / 250) as u64);
            s = nx;
        }
        let cfg = cfg.check().unwrap();
        let c0 = bench::process_cpu_ns();
        let t0 = std::time::Instant::now();
        let model = mbns::model::train(&t, "linear", &cfg, 0, None, &mut |_| {}).unwrap();
        let wall = t0.elapsed().as_secs_f64();
        let cpu = c0
            .zip(bench::process_cpu_ns())
            .map(|(a, b)| (b - a) as f64 * 1e-9);
        println!(
            "{{\"fit_transitions\":{n},\"epochs\":{},\"steps\":{},\"holdout_loss\":{:.4},\"wall_s\":{wall:.3},\"cpu_s\":{:.3}}}",
            model.summary.epochs,
            model.summary.steps,
            model.summary.holdout_loss,
            cpu.unwrap_or(f64::NAN)
        );
    }
    if what == "all" || what == "rollout" {
        let b = bench::rollout_bench(22, 20, &cfg, 200, 100, 10);
        println!("{}", serde_json::to_string(&b).unwrap());
    }
}
