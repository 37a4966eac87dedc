//! `mbns bench --json`: every `env` figure the README's speed table quotes is printed, named as
//! documented, finite and positive; `train` names the kernel path it ran.

use std::process::Command;

#[test]
fn bench_env_prints_every_figure() {
    let o = Command::new(env!("CARGO_BIN_EXE_mbns"))
        .args(["bench", "env", "--json", "--quiet", "--repeats", "1"])
        .output()
        .expect("run mbns");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let out = String::from_utf8(o.stdout).expect("utf-8");
    let mut names = vec![];
    for line in out.lines() {
        let v: serde_json::Value = serde_json::from_str(line).expect("one JSON object per line");
        let name = v["name"].as_str().expect("name").to_string();
        let value = v["value"].as_f64().expect("numeric value");
        assert!(value.is_finite() && value > 0.0, "{name} = {value}");
        assert_eq!(v["unit"], "steps/s", "{name}");
        names.push(name);
    }
    for want in [
        "ball_in_cup.env_steps_per_s",
        "redundant_arm.env_steps_per_s",
        "ball_in_cup.env_steps_per_s_open_loop",
        "redundant_arm.env_steps_per_s_open_loop",
    ] {
        assert!(names.iter().any(|n| n == want), "{want} missing from {names:?}");
    }
}

/// `mbns bench train --json`: the kernel path it names is the one the library dispatches to, for
/// each precision, and `MBNS_BF16=portable` selects the portable bf16 path.
#[test]
fn bench_train_names_the_dispatched_path() {
    let run = |precision: &str, portable: bool| -> (String, f64) {
        let mut c = Command::new(env!("CARGO_BIN_EXE_mbns"));
        c.args([
            "bench",
            "train",
            "--json",
            "--quiet",
            "--repeats",
            "1",
            "--precision",
            precision,
        ]);
        // Otherwise the child inherits this process's environment, as `kernel_name` below reads it.
        if portable {
            c.env("MBNS_BF16", "portable");
        }
        let o = c.output().expect("run mbns");
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let (mut kernel, mut step, mut peak, mut fraction) = (String::new(), f64::NAN, f64::NAN, f64::NAN);
        for line in String::from_utf8(o.stdout).expect("utf-8").lines() {
            let v: serde_json::Value = serde_json::from_str(line).expect("JSON line");
            let name = v["name"].as_str().unwrap_or_default();
            match name {
                "kernel" => kernel = v["value"].as_str().expect("path").to_string(),
                "redundant_arm.train_step_ms" => step = v["value"].as_f64().expect("ms"),
                "redundant_arm.train_peak_fraction" => fraction = v["value"].as_f64().expect("fraction"),
                // The denominator: the fastest of short repeats of the FMA loop, named so.
                _ if name.starts_with("peak.") && name.ends_with("t_gflops_best") => {
                    peak = v["value"].as_f64().expect("GFLOP/s")
                }
                _ => {}
            }
        }
        assert!(step.is_finite() && step > 0.0, "{precision}: step {step}");
        // x86-64 has a peak path for every precision (AVX2 at least on this project's CPUs).
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
            assert!(peak.is_finite() && peak > 0.0, "{precision}: peak {peak}");
            assert!(
                fraction.is_finite() && fraction > 0.0,
                "{precision}: fraction {fraction}"
            );
        }
        (kernel, step)
    };
    use mbns::model::Precision;
    assert_eq!(run("f32", false).0, Precision::F32.kernel_name());
    assert_eq!(run("bf16", false).0, Precision::Bf16.kernel_name());
    assert_eq!(run("bf16", true).0, "bf16_portable");
}
