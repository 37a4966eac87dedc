//! `mbns rollout` and `mbns envs` end to end: outputs, determinism across thread counts, bad input.

use std::path::{Path, PathBuf};

use mbns::data::npz::{Array, Npz, write_npy, write_npz};

mod common;
use common::{mbns, mbns_threads, npy_bytes, random_params, s};

#[test]
fn envs_lists_every_environment() {
    let o = mbns(&["envs"]);
    assert!(o.status.success());
    let t = String::from_utf8(o.stdout).unwrap();
    for name in ["ball_in_cup", "redundant_arm", "redundant_arm_no_walls"] {
        assert!(t.lines().any(|l| l.starts_with(name)), "{t}");
    }
    assert!(t.contains("213") && t.contains("560"), "{t}");
}

#[test]
fn rollout_writes_the_documented_layout_and_is_thread_count_independent() {
    let dir = tempfile::tempdir().unwrap();
    for (env, p) in [("ball_in_cup", 213), ("redundant_arm", 560)] {
        let n = 12;
        let params_path = dir.path().join(format!("{env}.npy"));
        write_npy(&params_path, &[n, p], &random_params(n, p, 3)).unwrap();
        let out1 = dir.path().join(format!("{env}-1.npz"));
        let out2 = dir.path().join(format!("{env}-2.npz"));
        for (out, t) in [(&out1, 1), (&out2, 2)] {
            let o = mbns_threads(
                &[
                    "rollout",
                    "--env",
                    env,
                    "--params",
                    s(&params_path),
                    "--out",
                    s(out),
                ],
                t,
            );
            assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        }
        assert_eq!(
            std::fs::read(&out1).unwrap(),
            std::fs::read(&out2).unwrap(),
            "{env}: 1 vs 2 threads"
        );

        let f = Npz::read(&out1).unwrap();
        let e = mbns::env::make(env).unwrap();
        let (h, od, ad) = (e.horizon(), e.obs_dim(), e.act_dim());
        let (ss, states) = f.floats("states").unwrap();
        assert_eq!(ss, vec![n, h + 1, od]);
        let (sa, actions) = f.floats("actions").unwrap();
        assert_eq!(sa, vec![n, h, ad]);
        let (sl, lengths) = f.ints("lengths").unwrap();
        assert_eq!(sl, vec![n]);
        assert_eq!(f.floats("params").unwrap().1, random_params(n, p, 3));
        let (sb, bd) = f.floats("bd").unwrap();
        assert_eq!(sb, vec![n, e.bd_dim()]);
        let mut reset = vec![0.0; od];
        e.episode().reset(&mut reset);
        for i in 0..n {
            let len = lengths[i] as usize;
            assert!(len >= 1 && len <= h);
            let st = &states[i * (h + 1) * od..(i + 1) * (h + 1) * od];
            assert_eq!(&st[..od], &reset[..], "reset state first");
            assert!(st[..(len + 1) * od].iter().all(|x| x.is_finite()));
            assert!(
                st[(len + 1) * od..].iter().all(|x| x.is_nan()),
                "NaN after the last state"
            );
            let ac = &actions[i * h * ad..(i + 1) * h * ad];
            assert!(ac[..len * ad].iter().all(|x| (-1.0..=1.0).contains(x)));
            assert!(ac[len * ad..].iter().all(|x| x.is_nan()));
            let mut want = vec![0.0; e.bd_dim()];
            e.descriptor(&st[len * od..(len + 1) * od], &mut want);
            assert_eq!(&bd[i * e.bd_dim()..(i + 1) * e.bd_dim()], &want[..]);
        }
    }
}

#[test]
fn rollout_reads_the_params_array_of_an_npz_in_float32() {
    let dir = tempfile::tempdir().unwrap();
    let inp = dir.path().join("in.npz");
    let p32: Vec<f32> = random_params(2, 213, 1).iter().map(|&x| x as f32).collect();
    write_npz(&inp, &[("params", Array::f32(&[2, 213], p32))]).unwrap();
    let out = dir.path().join("out.npz");
    let o = mbns(&[
        "rollout",
        "--env",
        "ball_in_cup",
        "--params",
        s(&inp),
        "--out",
        s(&out),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(
        Npz::read(&out).unwrap().floats("states").unwrap().0,
        vec![2, 301, 6]
    );
}

/// Runs a rollout that must fail: exit code 2, a short stderr naming `needle`, no output file.
fn assert_rejected(env: &str, params: &Path, needle: &str) {
    let dir = tempfile::tempdir().unwrap();
    let out: PathBuf = dir.path().join("out.npz");
    let o = mbns(&["rollout", "--env", env, "--params", s(params), "--out", s(&out)]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains(needle), "expected '{needle}' in: {err}");
    assert!(!err.contains("panicked"), "{err}");
    assert!(err.lines().count() <= 3, "{err}");
    assert_eq!(
        std::fs::read_dir(dir.path()).unwrap().count(),
        0,
        "nothing written"
    );
}

#[test]
fn bad_input_is_a_short_error_with_exit_code_2_and_no_output() {
    let dir = tempfile::tempdir().unwrap();
    let good = dir.path().join("good.npy");
    write_npy(&good, &[2, 213], &random_params(2, 213, 0)).unwrap();
    assert_rejected("no_such_env", &good, "no_such_env");

    let wide = dir.path().join("wide.npy");
    write_npy(&wide, &[2, 100], &random_params(2, 100, 0)).unwrap();
    assert_rejected("ball_in_cup", &wide, "100 columns");

    let mut v = random_params(2, 213, 0);
    v[300] = f64::NAN;
    let nan = dir.path().join("nan.npy");
    write_npy(&nan, &[2, 213], &v).unwrap();
    assert_rejected("ball_in_cup", &nan, "NaN");
    v[300] = f64::NEG_INFINITY;
    let inf = dir.path().join("inf.npy");
    write_npy(&inf, &[2, 213], &v).unwrap();
    assert_rejected("ball_in_cup", &inf, "inf");

    let ints = dir.path().join("ints.npy");
    let payload: Vec<u8> = (0..426i64).flat_map(|x| x.to_le_bytes()).collect();
    std::fs::write(&ints, npy_bytes("<i8", "(2, 213)", &payload)).unwrap();
    assert_rejected("ball_in_cup", &ints, "int64");

    let corrupt = dir.path().join("corrupt.npy");
    let mut bytes = std::fs::read(&good).unwrap();
    bytes.truncate(bytes.len() / 2);
    std::fs::write(&corrupt, &bytes).unwrap();
    assert_rejected("ball_in_cup", &corrupt, "corrupt.npy");

    let garbage = dir.path().join("garbage.npz");
    std::fs::write(&garbage, b"this is not numpy").unwrap();
    assert_rejected("ball_in_cup", &garbage, "garbage.npz");

    assert_rejected("ball_in_cup", &dir.path().join("missing.npy"), "missing.npy");
}
