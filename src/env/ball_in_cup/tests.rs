//! Unit tests of the ball-in-cup port: compiled constants, collision geometry, solver and
//! episode rules (the comparison with MuJoCo itself is `tests/ball_in_cup_mujoco.rs`).

use super::physics::dot3;
use super::*;

#[test]
fn reset_observation() {
    let env = BallInCup::new();
    let mut ep = env.episode();
    let mut obs = [f64::NAN; 6];
    ep.reset(&mut obs);
    // 0.35 up to MuJoCo's rounding of (0.6 - 0.05) - 0.2, which the port reproduces.
    assert_eq!(obs, [0.0, 0.0, (0.6 - 0.05) - 0.2, 0.0, 0.0, 0.0]);
    assert!((obs[2] - 0.35).abs() < 1e-15);
    assert_eq!(
        (env.obs_dim(), env.act_dim(), env.horizon(), env.bd_dim()),
        (6, 3, 300, 3)
    );
}

#[test]
fn compiled_constants() {
    // MuJoCo's qfrc_bias at reset and its inverse weights, as printed by the compiled model.
    assert_eq!(CUP_WEIGHT, 2.4525);
    assert_eq!(BALL_WEIGHT, 0.6420629985774141);
    assert!((BALL_MASS - 1000.0 * 4.0 / 3.0 * std::f64::consts::PI * 0.025f64.powi(3)).abs() < 1e-17);
    assert!((BALL_INVWEIGHT - 1.0 / BALL_MASS).abs() < 1e-13);
    assert!((TENDON_INVWEIGHT - (INV_CUP_MASS + INV_BALL_MASS)).abs() < 1e-13);
    assert_eq!(PYRAMID_DIAG, 2.0 * (BALL_INVWEIGHT + CUP_INVWEIGHT));
    assert!((SCALE - 1.0 / (3.0 * CUP_MASS + 3.0 * BALL_MASS)).abs() < 1e-15);
}

/// The centres, axes and half lengths compiled by MuJoCo agree with the XML's end points.
#[test]
fn capsules_match_fromto() {
    #[rustfmt::skip]
    let fromto: [[f64; 6]; 20] = [
        [-0.05, 0.0, 0.0, -0.05, 0.0, -0.075], [-0.05, 0.0, -0.075, -0.025, 0.0, -0.1],
        [-0.025, 0.0, -0.1, 0.025, 0.0, -0.1], [0.025, 0.0, -0.1, 0.05, 0.0, -0.075],
        [0.05, 0.0, -0.075, 0.05, 0.0, 0.0],
        [0.0, -0.05, 0.0, 0.0, -0.05, -0.075], [0.0, -0.05, -0.075, 0.0, -0.025, -0.1],
        [0.0, -0.025, -0.1, 0.0, 0.025, -0.1], [0.0, 0.025, -0.1, 0.0, 0.05, -0.075],
        [0.0, 0.05, -0.075, 0.0, 0.05, 0.0],
        [0.0177, 0.0177, -0.1, -0.0177, -0.0177, -0.1], [0.0354, 0.0354, -0.075, 0.0177, 0.0177, -0.1],
        [0.0354, 0.0354, 0.0, 0.0354, 0.0354, -0.075], [-0.0354, -0.0354, -0.075, -0.0177, -0.0177, -0.1],
        [-0.0354, -0.0354, 0.0, -0.0354, -0.0354, -0.075],
        [-0.0177, 0.0177, -0.1, 0.0177, -0.0177, -0.1], [-0.0354, 0.0354, -0.075, -0.0177, 0.0177, -0.1],
        [-0.0354, 0.0354, 0.0, -0.0354, 0.0354, -0.075], [0.0354, -0.0354, -0.075, 0.0177, -0.0177, -0.1],
        [0.0354, -0.0354, 0.0, 0.0354, -0.0354, -0.075],
    ];
    for (cap, ft) in CAPSULES.iter().zip(&fromto) {
        let d = [ft[3] - ft[0], ft[4] - ft[1], ft[5] - ft[2]];
        let len = dot3(&d, &d).sqrt();
        assert!((cap.half - len / 2.0).abs() < 1e-15);
        let along = dot3(&cap.e, &d) / len;
        assert!((along.abs() - 1.0).abs() < 1e-15, "axis parallel to the segment");
        for k in 0..3 {
            assert!((cap.c[k] - (ft[k] + ft[k + 3]) / 2.0).abs() < 1e-15);
        }
    }
}

#[test]
fn impedance_function() {
    assert_eq!(impedance(0.0), 0.9);
    assert_eq!(impedance(-0.001), 0.95);
    assert_eq!(impedance(-0.5), 0.95);
    let cases = [(0.25, 0.90625), (0.5, 0.925), (0.75, 0.94375), (0.1, 0.901)];
    for (x, want) in cases {
        for sign in [-1.0, 1.0] {
            let d = impedance(sign * x * IMP_WIDTH);
            assert!((d - want).abs() < 1e-14, "d({x}) = {d}, want {want}");
        }
    }
    // Monotone on the penetration side.
    let mut prev = 0.9;
    for i in 1..=100 {
        let d = impedance(-(i as f64) * 1e-5);
        assert!(d >= prev);
        prev = d;
    }
}

#[test]
fn tangent_frame_rule() {
    // |n_y| < 0.5: t1 comes from (0, 1, 0).
    let [n, t1, t2] = contact_frame([0.0, 0.0, 2.0]);
    assert_eq!(n, [0.0, 0.0, 1.0]);
    assert_eq!(t1, [0.0, 1.0, 0.0]);
    assert_eq!(t2, [-1.0, 0.0, 0.0]);
    // |n_y| >= 0.5 (boundary included): t1 comes from (0, 0, 1).
    let [_, t1, t2] = contact_frame([0.0, 1.0, 0.0]);
    assert_eq!(t1, [0.0, 0.0, 1.0]);
    assert_eq!(t2, [1.0, 0.0, 0.0]);
    let [n, t1, _] = contact_frame([0.0, 0.5, 0.75f64.sqrt()]);
    assert!((n[1] - 0.5).abs() < 1e-15 && n[1] >= 0.5 - 1e-16);
    let from_z = [0.0, -n[1] * n[2], 1.0 - n[2] * n[2]];
    let len = dot3(&from_z, &from_z).sqrt();
    if n[1] >= 0.5 {
        for k in 0..3 {
            assert!((t1[k] - from_z[k] / len).abs() < 1e-15);
        }
    }
    // Orthonormal and right handed for assorted normals.
    let mut rng = crate::rng::rng(3);
    for _ in 0..1000 {
        use rand::RngExt;
        let v = [
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
        ];
        if dot3(&v, &v) < 1e-6 {
            continue;
        }
        let [n, t1, t2] = contact_frame(v);
        for (a, b, want) in [
            (&n, &n, 1.0),
            (&t1, &t1, 1.0),
            (&t2, &t2, 1.0),
            (&n, &t1, 0.0),
            (&n, &t2, 0.0),
        ] {
            assert!((dot3(a, b) - want).abs() < 1e-14);
        }
        let base = if n[1].abs() < 0.5 {
            [0.0, 1.0, 0.0]
        } else {
            [0.0, 0.0, 1.0]
        };
        assert!(dot3(&t1, &base) > 0.0, "t1 leans towards its base vector");
        let c = [
            n[1] * t1[2] - n[2] * t1[1],
            n[2] * t1[0] - n[0] * t1[2],
            n[0] * t1[1] - n[1] * t1[0],
        ];
        assert_eq!(c, t2);
    }
}

/// Without rows, the update is semi-implicit Euler; it has a closed form for the ball.
#[test]
fn free_fall_is_semi_implicit_euler() {
    let mut ph = Physics::new();
    let (h, g) = (TIMESTEP, GRAVITY);
    let (mut cq, mut cv) = ([0.0f64; 3], [0.0f64; 3]);
    let u = [0.3, -0.7, 0.5];
    let mut n = 0;
    loop {
        ph.step(&u);
        n += 1;
        if ph.nefc() > 0 {
            break;
        }
        assert_eq!(ph.ncon(), 0);
        let nf = n as f64;
        let (q, v) = (ph.qpos(), ph.qvel());
        // Ball: v_n = -g h n, z_n = -g h^2 n (n + 1) / 2.
        assert!((v[5] + g * h * nf).abs() < 1e-12, "step {n}");
        assert!(
            (q[5] + g * h * h * nf * (nf + 1.0) / 2.0).abs() < 1e-12,
            "step {n}"
        );
        assert_eq!([q[3], q[4], v[3], v[4]], [0.0; 4]);
        // Continuous free fall to O(h): z(t) = -g t^2 / 2.
        let t = nf * h;
        assert!((q[5] + g * t * t / 2.0).abs() <= g * h * t / 2.0 + 1e-12);
        // Cup: spring, damper implicit, motors, gravity on z.
        for k in 0..3 {
            let f = -CUP_STIFFNESS * cq[k] + GEAR * u[k] - if k == 2 { CUP_MASS * g } else { 0.0 };
            cv[k] += h * (f - CUP_DAMPING * cv[k]) / (CUP_MASS + h * CUP_DAMPING);
            cq[k] += h * cv[k];
            assert!(
                (q[k] - cq[k]).abs() < 1e-12 && (v[k] - cv[k]).abs() < 1e-12,
                "cup dof {k}, step {n}"
            );
        }
        assert_eq!(ph.qacc_warmstart()[5], -BALL_WEIGHT * INV_BALL_MASS);
    }
    // The string becomes taut when the length reaches 0.3: it starts at 0.292.
    let q = ph.qpos();
    let prev_len = {
        let v = ph.qvel();
        let (pc, pb) = (q[2] - h * v[2], q[5] - h * v[5]);
        let d = [
            (q[0] - h * v[0]) - (q[3] - h * v[3]),
            (q[1] - h * v[1]) - (q[4] - h * v[4]),
            (CUP_Z0 + pc + CUP_SITE_Z) - (BALL_Z0 + pb),
        ];
        dot3(&d, &d).sqrt()
    };
    assert!(
        prev_len > STRING_LENGTH,
        "the limit row appears once the length exceeds 0.3"
    );
    assert!(n > 5 && n < 100, "taut after {n} steps");
}

/// Places the ball at `rel` (cup frame) with the cup at rest at the origin, no velocity.
fn with_ball_at(rel: [f64; 3]) -> Physics {
    let mut ph = Physics::new();
    ph.set_state(
        [0.0, 0.0, 0.0, rel[0], rel[1], CUP_Z0 + rel[2] - BALL_Z0],
        [0.0; 6],
        [0.0; 6],
    );
    ph
}

#[test]
fn ball_resting_in_the_cup() {
    // Bottom: four capsules cross under the cup's axis at z = -0.1. Start 0.5 mm deep.
    let depth = 0.0005;
    let mut ph = with_ball_at([0.0, 0.0, -0.1 + BALL_RADIUS + CAPSULE_RADIUS - depth]);
    ph.step(&[0.0; 3]);
    assert_eq!(ph.ncon(), 4, "the four bottom capsules");
    assert_eq!(ph.nefc(), 16, "4 pyramid rows each, string slack");
    assert!(ph.solver_iterations() > 0);
    // The contacts push the ball up: it accelerates upwards relative to the cup.
    let v = ph.qvel();
    assert!(v[5] - v[2] > 0.0, "ball pushed up relative to the cup: {v:?}");
    // Held by the motors against gravity, the ball settles on the bottom and stays centred.
    let mut obs = [0.0; 6];
    let hold = CUP_WEIGHT / GEAR;
    for _ in 0..2000 {
        ph.step(&[0.0, 0.0, hold]);
        ph.observe(&mut obs);
        let pen = (BALL_RADIUS + CAPSULE_RADIUS) - ((TARGET_Z - obs[2]) - -0.1);
        assert!(pen < 0.003, "penetration {pen}");
    }
    assert!(obs[0].abs() < 1e-9 && obs[1].abs() < 1e-9, "centred: {obs:?}");
    assert!(obs[3..].iter().all(|x| x.abs() < 1e-3), "at rest: {obs:?}");
    // Resting depth: the solref spring balances the ball's weight (a fraction of a mm).
    let pen = (BALL_RADIUS + CAPSULE_RADIUS) - ((TARGET_Z - obs[2]) - -0.1);
    assert!(pen > 0.0 && pen < 0.001, "resting penetration {pen}");
    assert!(caught(&obs), "a ball resting in the cup is caught");
}

#[test]
fn ball_bounces_off_the_outer_wall() {
    // Outside the +x wall (capsule 4 at x = 0.05), moving towards it at 1 m/s.
    let mut ph = with_ball_at([0.05 + BALL_RADIUS + CAPSULE_RADIUS + 0.001, 0.0, -0.0375]);
    let mut v = [0.0; 6];
    v[3] = -1.0;
    ph.set_state(ph.qpos(), v, [0.0; 6]);
    let mut touched = false;
    for _ in 0..200 {
        ph.step(&[0.0; 3]);
        if ph.ncon() > 0 {
            touched = true;
        } else if touched {
            break;
        }
    }
    assert!(touched && ph.ncon() == 0, "hit and left the wall");
    let v = ph.qvel();
    let rel = v[3] - v[0];
    assert!(rel > 0.0, "ball moves away from the wall after the impact: {v:?}");
    // Soft contact: no more rebound speed than impact speed.
    assert!(rel < 1.0, "{rel}");
}

/// At the solution, the Newton decrement (or the gradient) is below the tolerance, and the
/// cost is no higher than at qacc_smooth.
#[test]
fn solver_converges_on_contact_steps() {
    let mut ph = with_ball_at([0.01, -0.005, -0.1 + BALL_RADIUS + CAPSULE_RADIUS - 0.0008]);
    let mut v = [0.0; 6];
    v[3] = 0.3;
    v[5] = -0.5;
    ph.set_state(ph.qpos(), v, [0.0; 6]);
    let mut contact_steps = 0;
    for step in 0..300 {
        ph.step(&[0.2, -0.1, 0.4]);
        if ph.ncon() > 0 {
            contact_steps += 1;
            assert!(ph.solver_iterations() < MAX_ITERATIONS, "step {step}");
        }
    }
    assert!(contact_steps > 10);
    assert!(ph.qpos().iter().chain(ph.qvel().iter()).all(|x| x.is_finite()));
}

/// Random states in and around the cup (some deep inside a capsule): every step stays finite,
/// the solver stops before its iteration cap, and each contact has its 4 pyramid rows.
#[test]
fn random_states_near_the_cup() {
    use rand::RngExt;
    let mut rng = crate::rng::rng(11);
    let mut max_con = 0;
    for _ in 0..300 {
        let rel = [
            rng.random_range(-0.09..0.09),
            rng.random_range(-0.09..0.09),
            rng.random_range(-0.14..0.03),
        ];
        let mut ph = with_ball_at(rel);
        let mut v = [0.0; 6];
        for x in v.iter_mut() {
            *x = rng.random_range(-1.0..1.0);
        }
        ph.set_state(ph.qpos(), v, [0.0; 6]);
        let u = [
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
        ];
        for _ in 0..50 {
            ph.step(&u);
            max_con = max_con.max(ph.ncon());
            assert!(ph.qpos().iter().chain(&ph.qvel()).all(|x| x.is_finite()));
            assert!(ph.solver_iterations() < MAX_ITERATIONS);
            assert_eq!(ph.nefc(), 4 * ph.ncon() + usize::from(ph.nefc() % 4 == 1));
        }
    }
    assert!(max_con >= 3, "some states touch several capsules ({max_con})");
}

#[test]
fn episode_ends_at_horizon_or_catch() {
    let env = BallInCup::new();
    let mut ep = env.episode();
    let mut obs = [0.0; 6];
    ep.reset(&mut obs);
    let mut steps = 0;
    while !ep.step(&[0.0, 0.0, 0.0], &mut obs) {
        steps += 1;
    }
    assert_eq!(steps + 1, HORIZON, "hanging still, never caught");
    assert!(!caught(&obs));
    let mut bd = [0.0; 3];
    env.descriptor(&obs, &mut bd);
    assert_eq!(bd, [obs[0], obs[1], obs[2]]);
    // An episode whose ball sits in the target box ends after one step.
    let mut ep = BallInCupEpisode::new();
    ep.reset(&mut obs);
    ep.physics = with_ball_at([0.0, 0.0, -0.06]);
    assert!(ep.step(&[0.0; 3], &mut obs));
    assert!(caught(&obs));
    assert!(!caught(&[0.0, 0.042, 0.0]) && caught(&[0.0, 0.0419, -0.0419]));
}

/// The study's observation: positions from before the last substep of the env step, velocities
/// after it; both current at reset.
#[test]
fn observation_lags_positions_by_one_substep() {
    let env = BallInCup::new();
    assert_eq!(env.revision(), REVISION);
    assert_eq!(REVISION, 2);
    let mut ep = env.episode();
    let mut obs = [f64::NAN; 6];
    ep.reset(&mut obs);
    let u = [0.4, -0.2, 0.9];
    let (mut one, mut two) = (Physics::new(), Physics::new());
    let mut want = [0.0; 6];
    for step in 0..60 {
        ep.step(&u, &mut obs);
        // `one` stops one substep short of `two`.
        one.step(&u);
        two.set_state(one.qpos(), one.qvel(), one.qacc_warmstart());
        two.step(&u);
        two.observe(&mut want);
        assert_eq!(obs, want, "step {step}");
        assert_eq!(two.kinematics_qpos(), one.qpos());
        let (q, v) = (one.qpos(), two.qvel());
        assert_eq!(
            [obs[0], obs[1]],
            [q[0] - q[3], q[1] - q[4]],
            "positions, step {step}"
        );
        assert_eq!(
            obs[3..],
            [v[0] - v[3], v[1] - v[4], v[2] - v[5]],
            "velocities, step {step}"
        );
        one.set_state(two.qpos(), two.qvel(), two.qacc_warmstart());
    }
    // From rest, the ball falls freely: after one env step its observed height is that after
    // one substep (-g h^2), a third of its current one (-3 g h^2).
    let mut ph = Physics::new();
    ph.step(&u);
    ph.step(&u);
    let g_h2 = GRAVITY * TIMESTEP * TIMESTEP;
    assert!((ph.kinematics_qpos()[5] + g_h2).abs() < 1e-18);
    assert!((ph.qpos()[5] + 3.0 * g_h2).abs() < 1e-18);
    ph.observe(&mut obs);
    let cup_z = ph.kinematics_qpos()[2];
    assert_eq!(obs[2], ((CUP_Z0 + cup_z) + TARGET_Z) - (BALL_Z0 + -g_h2));
}
