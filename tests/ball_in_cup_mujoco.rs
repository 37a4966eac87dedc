//! The native ball-in-cup port against trajectories recorded with MuJoCo itself.
//!
//! Fixtures: `tests/fixtures/bic_policies.npz` (closed-loop random controllers) and
//! `tests/fixtures/bic_actions.npz` (random actions held 5 steps), written by
//! `tools/record_bic_fixtures.py` (see its docstring to rerun). Every trajectory is replayed open
//! loop from its recorded actions, and the controller set also closed loop from its parameters.
//! The fixtures read the observation as the study did (`site_xpos` right after `mj_step`: the
//! positions before the last substep of the env step, the velocities after it).
//!
//! Asserted per trajectory: max abs difference over every observation value <= 1e-12 up to the
//! first step with a contact (the whole trajectory when there is none), <= 1e-9 over the whole
//! trajectory, and the same termination (catch) step. Run with `--nocapture` to see the worst
//! differences per kind.
//!
//! `larger_recorded_set` (ignored) runs the same checks on a set recorded elsewhere, e.g. with a
//! new seed: `python3 tools/record_bic_fixtures.py --seed 7 --out DIR ...`, then
//! `MBNS_BIC_FIXTURES=DIR cargo test --release --test ball_in_cup_mujoco -- --ignored --nocapture`.

use std::path::{Path, PathBuf};

use mbns::env::Env;
use mbns::env::ball_in_cup::{BallInCup, FRAME_SKIP, HORIZON, Physics, caught};
use mbns::policy::Controller;
use mbns::policy::rollout::run_episode;

const OBS: usize = 6;
const ACT: usize = 3;
const PREFIX_TOL: f64 = 1e-12;
const WHOLE_TOL: f64 = 1e-9;

/// The committed fixtures, `tests/fixtures`.
fn committed() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures")
}

/// The arrays of one fixture file.
struct Fixture {
    n: usize,
    obs: Vec<f64>,
    actions: Vec<f64>,
    lengths: Vec<i64>,
    ncon: Vec<i16>,
    nefc: Vec<i16>,
    niter: Vec<i16>,
    qpos: Vec<f64>,
    qvel: Vec<f64>,
    params: Option<Vec<f64>>,
}

fn read<T: npyz::Deserialize>(
    npz: &mut npyz::npz::NpzArchive<std::io::BufReader<std::fs::File>>,
    name: &str,
) -> (Vec<u64>, Vec<T>) {
    let arr = npz
        .by_name(name)
        .unwrap_or_else(|e| panic!("{name}: {e}"))
        .unwrap_or_else(|| panic!("array {name} missing"));
    let shape = arr.shape().to_vec();
    (
        shape,
        arr.into_vec::<T>().unwrap_or_else(|e| panic!("{name}: {e}")),
    )
}

fn load(path: &Path) -> Fixture {
    let mut npz = npyz::npz::NpzArchive::open(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let (shape, obs) = read::<f64>(&mut npz, "obs");
    assert_eq!(shape[1..], [HORIZON as u64 + 1, OBS as u64]);
    let n = shape[0] as usize;
    let (_, actions) = read::<f64>(&mut npz, "actions");
    let (_, lengths) = read::<i64>(&mut npz, "lengths");
    let (_, ncon) = read::<i16>(&mut npz, "ncon");
    let (_, nefc) = read::<i16>(&mut npz, "nefc");
    let (_, niter) = read::<i16>(&mut npz, "niter");
    let (_, qpos) = read::<f64>(&mut npz, "qpos");
    let (_, qvel) = read::<f64>(&mut npz, "qvel");
    let params = npz
        .by_name("params")
        .ok()
        .flatten()
        .map(|a| a.into_vec::<f64>().expect("params"));
    assert_eq!(actions.len(), n * HORIZON * ACT);
    assert_eq!(ncon.len(), n * HORIZON * FRAME_SKIP);
    Fixture {
        n,
        obs,
        actions,
        lengths,
        ncon,
        nefc,
        niter,
        qpos,
        qvel,
        params,
    }
}

/// Worst differences of one kind of replay, with the trajectory they come from.
#[derive(Default)]
struct Worst {
    prefix: (f64, usize),
    whole: (f64, usize),
    state: f64,
    /// mj_steps with constraint rows, and how many of them took MuJoCo's number of iterations.
    solves: usize,
    same_iterations: usize,
}

impl Worst {
    fn add(&mut self, prefix: f64, whole: f64, i: usize) {
        if prefix > self.prefix.0 {
            self.prefix = (prefix, i);
        }
        if whole > self.whole.0 {
            self.whole = (whole, i);
        }
    }
}

/// Env step in which the first contact occurs (`None` if never).
fn first_contact(f: &Fixture, i: usize) -> Option<usize> {
    let nc = &f.ncon[i * HORIZON * FRAME_SKIP..(i + 1) * HORIZON * FRAME_SKIP];
    nc.iter().position(|&c| c > 0).map(|p| p / FRAME_SKIP)
}

/// Compares a replayed observation sequence with the recorded one; returns (prefix, whole).
fn compare(f: &Fixture, i: usize, states: &[f64], len: usize, label: &str) -> (f64, f64) {
    let rec = &f.obs[i * (HORIZON + 1) * OBS..(i + 1) * (HORIZON + 1) * OBS];
    let rec_len = f.lengths[i] as usize;
    assert_eq!(len, rec_len, "{label} trajectory {i}: termination step");
    // Observations 0..=e are computed without any contact when the first contact is in step e.
    let prefix_end = first_contact(f, i).unwrap_or(rec_len);
    let (mut prefix, mut whole) = (0.0f64, 0.0f64);
    for t in 0..=len {
        for k in 0..OBS {
            let d = (states[t * OBS + k] - rec[t * OBS + k]).abs();
            assert!(d.is_finite(), "{label} trajectory {i}: non-finite at step {t}");
            whole = whole.max(d);
            if t <= prefix_end {
                prefix = prefix.max(d);
            }
        }
    }
    assert!(
        prefix <= PREFIX_TOL,
        "{label} trajectory {i}: {prefix:e} before the first contact (step {prefix_end})"
    );
    assert!(
        whole <= WHOLE_TOL,
        "{label} trajectory {i}: {whole:e} over the trajectory"
    );
    (prefix, whole)
}

/// Open loop on the physics directly: also checks qpos/qvel and the contact count per mj_step,
/// and counts the steps whose Newton iterations agree with MuJoCo's.
fn replay_physics(f: &Fixture, i: usize, worst: &mut Worst) -> (Vec<f64>, usize, f64) {
    let mut ph = Physics::new();
    let mut states = vec![f64::NAN; (HORIZON + 1) * OBS];
    ph.observe(&mut states[..OBS]);
    let mut state_diff = 0.0f64;
    let mut len = HORIZON;
    let contact_end = first_contact(f, i).map_or(HORIZON * FRAME_SKIP, |e| e * FRAME_SKIP + FRAME_SKIP);
    for t in 0..HORIZON {
        let a = &f.actions[(i * HORIZON + t) * ACT..][..ACT];
        if a[0].is_nan() {
            break;
        }
        for k in 0..FRAME_SKIP {
            ph.step(&[a[0], a[1], a[2]]);
            let j = t * FRAME_SKIP + k;
            let jj = i * HORIZON * FRAME_SKIP + j;
            if j < contact_end {
                assert_eq!(
                    ph.ncon(),
                    f.ncon[jj] as usize,
                    "trajectory {i}: contacts in mj_step {j}"
                );
            }
            if f.nefc[jj] > 0 {
                worst.solves += 1;
                worst.same_iterations += (ph.solver_iterations() as i16 == f.niter[jj]) as usize;
            }
        }
        ph.observe(&mut states[(t + 1) * OBS..(t + 2) * OBS]);
        let off = (i * (HORIZON + 1) + t + 1) * 6;
        for k in 0..6 {
            state_diff = state_diff.max((ph.qpos()[k] - f.qpos[off + k]).abs());
            state_diff = state_diff.max((ph.qvel()[k] - f.qvel[off + k]).abs());
        }
        if caught(&states[(t + 1) * OBS..(t + 2) * OBS]) {
            len = t + 1;
            break;
        }
    }
    (states, len, state_diff)
}

fn open_loop(f: &Fixture, label: &str) -> Worst {
    let env = BallInCup::new();
    let mut worst = Worst::default();
    for i in 0..f.n {
        // Through the Env trait, as `rollout_actions` runs it.
        let mut states = vec![f64::NAN; (HORIZON + 1) * OBS];
        let mut actions = vec![f64::NAN; HORIZON * ACT];
        let rec = &f.actions[i * HORIZON * ACT..(i + 1) * HORIZON * ACT];
        let len = run_episode(
            &env,
            |t, _obs, a| a.copy_from_slice(&rec[t * ACT..(t + 1) * ACT]),
            &mut states,
            &mut actions,
        );
        let (p, w) = compare(f, i, &states, len, label);
        worst.add(p, w, i);
        // The bare physics gives the same observations, and matches qpos/qvel.
        let (states2, len2, sd) = replay_physics(f, i, &mut worst);
        assert_eq!(len2, len);
        assert_eq!(states2[..(len + 1) * OBS], states[..(len + 1) * OBS]);
        worst.state = worst.state.max(sd);
    }
    worst
}

fn closed_loop(f: &Fixture, label: &str) -> Worst {
    let env = BallInCup::new();
    let ctrl = Controller::new(env.obs_dim(), env.act_dim());
    let p = ctrl.n_params();
    let params = f.params.as_ref().expect("closed-loop fixture has params");
    let mut worst = Worst::default();
    for i in 0..f.n {
        let pr = &params[i * p..(i + 1) * p];
        let mut states = vec![f64::NAN; (HORIZON + 1) * OBS];
        let mut actions = vec![f64::NAN; HORIZON * ACT];
        let len = run_episode(&env, |_t, obs, a| ctrl.act(pr, obs, a), &mut states, &mut actions);
        let (pd, w) = compare(f, i, &states, len, label);
        worst.add(pd, w, i);
    }
    worst
}

fn describe(f: &Fixture) -> String {
    let caught = f.lengths.iter().filter(|&&l| (l as usize) < HORIZON).count();
    let contact = (0..f.n).filter(|&i| first_contact(f, i).is_some()).count();
    format!("{} trajectories, {contact} with contact, {caught} caught", f.n)
}

fn report(label: &str, w: &Worst) {
    println!(
        "{label:<28} no-contact prefix max |d obs| = {:.3e} (traj {}), whole trajectory = {:.3e} (traj {}){}",
        w.prefix.0,
        w.prefix.1,
        w.whole.0,
        w.whole.1,
        if w.solves > 0 {
            format!(
                ", qpos/qvel = {:.3e}; Newton iterations as MuJoCo in {}/{} mj_steps with rows",
                w.state, w.same_iterations, w.solves
            )
        } else {
            String::new()
        }
    );
}

fn check_policies(path: &Path) {
    let f = load(path);
    println!("{}: {}", path.display(), describe(&f));
    let cl = closed_loop(&f, "policies closed loop");
    report("policies, closed loop", &cl);
    let ol = open_loop(&f, "policies open loop");
    report("policies, open loop", &ol);
}

fn check_actions(path: &Path) {
    let f = load(path);
    println!("{}: {}", path.display(), describe(&f));
    let ol = open_loop(&f, "random actions");
    report("random actions, open loop", &ol);
}

#[test]
fn random_controllers_match_mujoco() {
    check_policies(&committed().join("bic_policies.npz"));
}

#[test]
fn random_actions_match_mujoco() {
    check_actions(&committed().join("bic_actions.npz"));
}

/// Physics-level runs with up to 6 simultaneous contacts (`bic_multicontact.npz`): every mj_step
/// of MuJoCo redone by the port from the same initial state, same controls.
#[test]
fn multiple_contacts_match_mujoco() {
    check_multicontact(&committed().join("bic_multicontact.npz"));
}

/// The same checks on the files of `$MBNS_BIC_FIXTURES` (a set recorded with
/// `tools/record_bic_fixtures.py --seed S --out DIR`); a file missing there is skipped, but at
/// least one must be present.
#[test]
#[ignore = "needs MBNS_BIC_FIXTURES=DIR, a set recorded by tools/record_bic_fixtures.py"]
fn larger_recorded_set() {
    let dir = PathBuf::from(std::env::var_os("MBNS_BIC_FIXTURES").expect("set MBNS_BIC_FIXTURES=DIR"));
    let mut found = 0;
    for (name, check) in [
        ("bic_policies.npz", check_policies as fn(&Path)),
        ("bic_actions.npz", check_actions),
        ("bic_multicontact.npz", check_multicontact),
    ] {
        let path = dir.join(name);
        if path.exists() {
            check(&path);
            found += 1;
        }
    }
    assert!(found > 0, "no fixture file in {}", dir.display());
}

fn check_multicontact(path: &Path) {
    let mut npz = npyz::npz::NpzArchive::open(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let (shape, qpos) = read::<f64>(&mut npz, "qpos");
    let (n, steps) = (shape[0] as usize, shape[1] as usize);
    let (_, qvel) = read::<f64>(&mut npz, "qvel");
    let (_, qpos0) = read::<f64>(&mut npz, "qpos0");
    let (_, qvel0) = read::<f64>(&mut npz, "qvel0");
    let (_, ctrl) = read::<f64>(&mut npz, "ctrl");
    let (_, ncon) = read::<i16>(&mut npz, "ncon");
    let (_, niter) = read::<i16>(&mut npz, "niter");
    let (mut worst, mut max_con, mut iter_same, mut contact_steps) = (0.0f64, 0, 0, 0);
    for i in 0..n {
        let mut ph = Physics::new();
        let q0: [f64; 6] = qpos0[i * 6..(i + 1) * 6].try_into().unwrap();
        let v0: [f64; 6] = qvel0[i * 6..(i + 1) * 6].try_into().unwrap();
        ph.set_state(q0, v0, [0.0; 6]);
        for j in 0..steps {
            let c = &ctrl[(i * steps + j) * 3..][..3];
            ph.step(&[c[0], c[1], c[2]]);
            let off = (i * steps + j) * 6;
            for k in 0..6 {
                worst = worst.max((ph.qpos()[k] - qpos[off + k]).abs());
                worst = worst.max((ph.qvel()[k] - qvel[off + k]).abs());
            }
            assert_eq!(
                ph.ncon() as i16,
                ncon[i * steps + j],
                "scenario {i}, mj_step {j}: contacts"
            );
            max_con = max_con.max(ph.ncon());
            if ph.ncon() > 0 {
                contact_steps += 1;
                iter_same += (ph.solver_iterations() as i16 == niter[i * steps + j]) as usize;
            }
        }
    }
    println!(
        "multi-contact mj_steps: max |d qpos|, |d qvel| = {worst:.3e} over {n} x {steps} steps, \
         up to {max_con} contacts; Newton iterations equal to MuJoCo's in {iter_same}/{contact_steps} contact steps"
    );
    assert!(max_con >= 3);
    assert!(worst <= WHOLE_TOL, "{worst:e}");
}
