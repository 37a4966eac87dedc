//! Fuzz-style property test of the file readers (npz, npy, model, TOML configuration): random
//! bytes and small random mutations of valid files (flipped bits, overwritten, inserted and
//! deleted bytes, truncation, splices) must give either a value or a one-line error, never a
//! panic. The default suite runs a few thousand cases; the ignored test runs 100,000:
//!
//! `cargo test --release --test fuzz_readers -- --ignored --nocapture`

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::Path;

use mbns::data::npz::{Array, Compression, Npz, write_npy, write_npz_with};
use mbns::experiment::config::RunConfig;
use mbns::model::EnsembleModel;
use mbns::model::io;
use rand::{Rng, RngExt, SeedableRng};
use rand_pcg::Pcg64Mcg;

/// Valid inputs to mutate, by reader.
struct Seeds {
    npz: Vec<Vec<u8>>,
    model: Vec<u8>,
    toml: Vec<Vec<u8>>,
}

fn seeds() -> Seeds {
    let dir = tempfile::tempdir().unwrap();
    let arrays = [
        ("x", Array::f64(&[3, 4], (0..12).map(f64::from).collect())),
        ("y", Array::f32(&[2], vec![1.5, -2.0])),
        ("n", Array::i64(&[3], vec![7, -1, 0])),
        ("s", Array::string("random-actions")),
    ];
    let mut npz = vec![];
    for (i, c) in [Compression::Stored, Compression::Deflated]
        .into_iter()
        .enumerate()
    {
        let p = dir.path().join(format!("a{i}.npz"));
        write_npz_with(&p, &arrays, c).unwrap();
        npz.push(std::fs::read(&p).unwrap());
    }
    let p = dir.path().join("p.npy");
    write_npy(&p, &[2, 3], &[1.0, 2.0, 3.0, 4.0, 5.0, 6.0]).unwrap();
    npz.push(std::fs::read(&p).unwrap());

    // A tiny model trained on a few transitions of the arm.
    let env = mbns::env::make("redundant_arm").unwrap();
    let init = mbns::init::make("random-actions").unwrap();
    let tr = init.gather(env.as_ref(), 2, 0).unwrap();
    let mut data = mbns::data::Transitions::new(env.obs_dim(), env.act_dim());
    data.extend_from(&tr);
    let cfg = mbns::model::train::TrainConfig {
        members: 2,
        hidden: vec![4],
        weight_decay: vec![0.0, 0.0],
        max_steps: 2,
        ..Default::default()
    };
    let model = mbns::model::train::train(
        &data,
        "redundant_arm",
        &cfg.check().unwrap(),
        0,
        None,
        &mut |_| {},
    )
    .unwrap();
    let mp = dir.path().join("m.mbns");
    model.save(&mp).unwrap();
    let model_bytes = std::fs::read(&mp).unwrap();
    EnsembleModel::load(&mp).unwrap();

    let toml = vec![
        b"seed = 3\n[env]\nname = \"redundant_arm\"\n[init]\nmethod = \"rarph\"\nepisodes = 10\n[init.options]\nrarph_fraction = 0.25\n[model]\nmembers = 2\nhidden = [8, 8]\nweight_decay = [0.0, 0.0, 0.0]\n[ns]\nmu = 10\nlambda = 20\n[ns.mutation]\nkind = \"polynomial\"\neta = 20\nindpb = 0.2\n".to_vec(),
        RunConfig::default().to_toml().into_bytes(),
    ];
    Seeds {
        npz,
        model: model_bytes,
        toml,
    }
}

fn mutate(rng: &mut impl Rng, base: &[u8], pool: &[Vec<u8>]) -> Vec<u8> {
    let mut v = base.to_vec();
    let edits = 1 + rng.random_range(0..4);
    for _ in 0..edits {
        let len = v.len();
        match rng.random_range(0..7) {
            0 if len > 0 => {
                let i = rng.random_range(0..len);
                v[i] ^= 1 << rng.random_range(0..8);
            }
            1 if len > 0 => {
                let i = rng.random_range(0..len);
                v[i] = rng.random();
            }
            2 => {
                let i = rng.random_range(0..=len);
                v.insert(i, rng.random());
            }
            3 if len > 0 => {
                let i = rng.random_range(0..len);
                v.remove(i);
            }
            4 => v.truncate(rng.random_range(0..=len)),
            5 if len >= 8 => {
                // An interesting integer (0, 1, max, 2^62) over 8 bytes: sizes and counts.
                let i = rng.random_range(0..len - 7);
                let x: u64 = [0, 1, u64::MAX, 1 << 62, 0xffff_ffff][rng.random_range(0..5)];
                v[i..i + 8].copy_from_slice(&x.to_le_bytes());
            }
            _ => {
                // Splice a slice of another valid file in.
                let other = &pool[rng.random_range(0..pool.len())];
                if !other.is_empty() && len > 0 {
                    let a = rng.random_range(0..other.len());
                    let b = rng.random_range(a..=other.len().min(a + 64));
                    let at = rng.random_range(0..len);
                    v.splice(at..at, other[a..b].iter().copied());
                }
            }
        }
    }
    v
}

/// Feeds one input to `read`; a panic, or an error message that spans lines or is empty, fails.
fn check<T, E: std::fmt::Display>(
    what: &str,
    case: usize,
    input: &[u8],
    read: impl Fn(&[u8]) -> Result<T, E>,
) {
    match catch_unwind(AssertUnwindSafe(|| read(input))) {
        Ok(Ok(_)) => {}
        Ok(Err(e)) => {
            let m = e.to_string();
            assert!(
                !m.is_empty() && !m.contains('\n'),
                "{what} case {case}: error is not one line: {m:?}"
            );
        }
        Err(_) => {
            let keep = std::env::temp_dir().join(format!("mbns-fuzz-{what}-{case}.bin"));
            let _ = std::fs::write(&keep, input);
            panic!("{what} case {case} panicked; input kept in {}", keep.display());
        }
    }
}

fn fuzz(cases: usize, seed: u64) {
    let s = seeds();
    let mut pool: Vec<Vec<u8>> = s.npz.clone();
    pool.push(s.model.clone());
    pool.extend(s.toml.iter().cloned());
    let mut rng = Pcg64Mcg::seed_from_u64(seed);
    let path = Path::new("fuzz.npz");
    for case in 0..cases {
        let random = rng.random_range(0..10) == 0;
        let pick = rng.random_range(0..3);
        let input = if random {
            let n = rng.random_range(0..300);
            let mut v: Vec<u8> = (0..n).map(|_| rng.random()).collect();
            // Random bytes behind a real magic reach the parsers past their first check.
            let magic: &[u8] = [b"PK\x03\x04".as_slice(), b"\x93NUMPY\x01\x00", b"MBNSMODL"][pick];
            if rng.random() {
                v.splice(0..0, magic.iter().copied());
            }
            v
        } else {
            let base = match pick {
                0 => &s.npz[rng.random_range(0..s.npz.len())],
                1 => &s.model,
                _ => &s.toml[rng.random_range(0..s.toml.len())],
            };
            mutate(&mut rng, base, &pool)
        };
        match pick {
            0 => check("npz", case, &input, |b| {
                let f = Npz::from_bytes(path, b)?;
                // Touch every typed accessor as a reader of the file would.
                for name in ["x", "y", "n", "s", "arr_0"] {
                    let _ = f.floats(name);
                    let _ = f.ints(name);
                    let _ = f.string(name);
                }
                Ok::<_, mbns::Error>(())
            }),
            1 => check("model", case, &input, io::from_bytes),
            _ => check("toml", case, &input, |b| {
                let text = std::str::from_utf8(b).map_err(|e| e.to_string())?;
                let cfg = RunConfig::from_toml(text)?;
                cfg.check().map_err(|e| e.to_string()).map(|_| ())
            }),
        }
    }
}

#[test]
fn readers_survive_random_and_mutated_input() {
    fuzz(3_000, 1);
}

#[test]
#[ignore = "100,000 cases, about a minute: cargo test --release --test fuzz_readers -- --ignored"]
fn readers_survive_100k_random_and_mutated_inputs() {
    fuzz(100_000, 2);
}
