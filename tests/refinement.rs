//! Refinement works: on the walled arm, at the same budget of real evaluations, the model-based NS
//! loop with refinement ends with a lower model-vs-real descriptor error than bootstrap only.
//!
//! The pair is `experiments/refinement_arm.toml` and `experiments/bootstrap_arm.toml`: both spend
//! 160 real episodes and end by evaluating the 30 most novel members of their last search on the
//! model, and both final models were trained on 130 real episodes (130 random-action episodes;
//! or 10 random-action episodes plus 4 × 30 transferred individuals). Like for like, so the only
//! difference is where the model's data came from.
//!
//! The CI test runs 3 seeds; `cargo test --release --test refinement -- --ignored --nocapture`
//! runs 8.

use std::path::Path;

use mbns::experiment::{RunConfig, Silent, Summary, run};

fn run_pair(seed: u64, dir: &Path) -> (Summary, Summary) {
    let exp = Path::new(env!("CARGO_MANIFEST_DIR")).join("experiments");
    let one = |name: &str| {
        let mut cfg = RunConfig::from_file(&exp.join(format!("{name}.toml"))).unwrap();
        cfg.seed = seed;
        let checked = cfg.check().unwrap();
        run(&checked, &dir.join(format!("{name}-{seed}")), false, &mut Silent).unwrap()
    };
    (one("bootstrap_arm"), one("refinement_arm"))
}

fn mean(x: impl Iterator<Item = f64>) -> f64 {
    let v: Vec<f64> = x.collect();
    v.iter().sum::<f64>() / v.len() as f64
}

fn compare(seeds: std::ops::Range<u64>) {
    let dir = tempfile::tempdir().unwrap();
    let mut rows = vec![];
    println!("seed  bootstrap-only (transferred, test set)  refinement (transferred, test set)");
    for seed in seeds {
        let (b, r) = run_pair(seed, dir.path());
        assert_eq!(
            (b.real_evaluations, r.real_evaluations),
            (160, 160),
            "same budget"
        );
        assert_eq!((b.iterations, r.iterations), (1, 5));
        println!(
            "{seed:>4}  {:.3} {:.3}  {:.3} {:.3}",
            b.final_bd_error_median,
            b.final_test_bd_error_median,
            r.final_bd_error_median,
            r.final_test_bd_error_median
        );
        rows.push((b, r));
    }
    let m = |f: &dyn Fn(&(Summary, Summary)) -> f64| mean(rows.iter().map(f));
    let (bt, rt) = (
        m(&|p| p.0.final_bd_error_median),
        m(&|p| p.1.final_bd_error_median),
    );
    let (bs, rs) = (
        m(&|p| p.0.final_test_bd_error_median),
        m(&|p| p.1.final_test_bd_error_median),
    );
    println!("mean  {bt:.3} {bs:.3}  {rt:.3} {rs:.3}");
    assert!(
        rt < bt,
        "transferred individuals: refinement {rt:.3} vs bootstrap only {bt:.3}"
    );
    assert!(
        rs < bs,
        "fixed test set: refinement {rs:.3} vs bootstrap only {bs:.3}"
    );
}

#[test]
fn refinement_lowers_the_descriptor_error_at_equal_budget() {
    compare(0..3);
}

#[test]
#[ignore = "about 5 minutes on 2 cores"]
fn refinement_lowers_the_descriptor_error_over_eight_seeds() {
    compare(0..8);
}
