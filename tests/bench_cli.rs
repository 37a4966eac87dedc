//! `mbns bench env --json`: every figure the README's speed table quotes is printed, named as
//! documented, finite and positive.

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
