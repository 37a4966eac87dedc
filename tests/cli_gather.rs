//! `mbns gather`: the documented arrays, same seed same file, bad options rejected.

use mbns::data::npz::Npz;

mod common;
use common::mbns;

#[test]
fn gather_writes_transitions_and_is_reproducible() {
    let dir = tempfile::tempdir().unwrap();
    for method in [
        "random-actions",
        "random-policies",
        "rarph",
        "brownian",
        "colored-noise",
        "levy",
    ] {
        let a = dir.path().join(format!("{method}-a.npz"));
        let b = dir.path().join(format!("{method}-b.npz"));
        for out in [&a, &b] {
            let o = mbns(&[
                "gather",
                "--env",
                "ball_in_cup",
                "--init",
                method,
                "--episodes",
                "3",
                "--seed",
                "7",
                "--out",
                out.to_str().unwrap(),
            ]);
            assert!(
                o.status.success(),
                "{method}: {}",
                String::from_utf8_lossy(&o.stderr)
            );
        }
        assert_eq!(
            std::fs::read(&a).unwrap(),
            std::fs::read(&b).unwrap(),
            "{method}: same seed, same file"
        );
        let f = Npz::read(&a).unwrap();
        let (so, obs) = f.floats("obs").unwrap();
        let (_, next) = f.floats("next_obs").unwrap();
        let (sa, act) = f.floats("act").unwrap();
        let (_, lengths) = f.ints("lengths").unwrap();
        let (_, episode) = f.ints("episode").unwrap();
        assert_eq!(f.string("method").unwrap(), method);
        assert_eq!(f.ints("seed").unwrap().1, vec![7]);
        assert_eq!(lengths.len(), 3);
        let n: i64 = lengths.iter().sum();
        assert_eq!(so, vec![n as usize, 6]);
        assert_eq!(sa, vec![n as usize, 3]);
        assert!(act.iter().all(|x| (-1.0..=1.0).contains(x)));
        let mut reset = [0.0; 6];
        mbns::env::make("ball_in_cup")
            .unwrap()
            .episode()
            .reset(&mut reset);
        // Each episode starts from the reset state, and consecutive transitions chain.
        for t in 0..n as usize {
            if t == 0 || episode[t] != episode[t - 1] {
                assert_eq!(&obs[t * 6..t * 6 + 6], &reset);
            } else {
                assert_eq!(&obs[t * 6..t * 6 + 6], &next[(t - 1) * 6..t * 6]);
            }
        }
    }
}

#[test]
fn bad_initializer_options_are_rejected() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("x.npz");
    let out = out.to_str().unwrap();
    for (args, needle) in [
        (vec!["--init", "nope"], "nope"),
        (
            vec!["--init", "rarph", "--opt", "rarph_fraction=2"],
            "rarph_fraction",
        ),
        (vec!["--init", "rarph", "--opt", "repeat=abc"], "repeat"),
        (vec!["--init", "rarph", "--opt", "unknown_key=1"], "unknown_key"),
    ] {
        let mut full = vec![
            "gather",
            "--env",
            "redundant_arm",
            "--episodes",
            "2",
            "--out",
            out,
        ];
        full.extend(args);
        let o = mbns(&full);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{err}");
        assert!(err.contains(needle), "'{needle}' in {err}");
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
    }
}
