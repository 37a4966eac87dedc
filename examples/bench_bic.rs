//! Single-core throughput of the ball-in-cup port: env steps per second for closed-loop random
//! controllers (controller evaluation included), as `mbns rollout` runs them.
//!
//! `cargo run --release --example bench_bic [episodes]`

use std::time::Instant;

use mbns::env::Env;
use mbns::env::ball_in_cup::BallInCup;
use mbns::policy::Controller;
use rand::RngExt;

/// Time this thread has spent on a CPU (ns), from `/proc/thread-self/schedstat`: on a shared
/// machine, wall-clock time also counts the time other processes held the core.
fn cpu_ns() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    s.split_whitespace().next()?.parse().ok()
}

/// Seconds of wall clock and of on-CPU time since `(t, c)`.
fn since(t: Instant, c: Option<u64>) -> (f64, f64) {
    let wall = t.elapsed().as_secs_f64();
    let cpu = match (c, cpu_ns()) {
        (Some(a), Some(b)) => (b - a) as f64 * 1e-9,
        _ => wall,
    };
    (wall, cpu)
}

fn main() {
    let episodes: usize = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(2000);
    let env = BallInCup::new();
    let ctrl = Controller::new(env.obs_dim(), env.act_dim());
    let p = ctrl.n_params();
    let mut rng = mbns::rng::rng(7);
    let params: Vec<f64> = (0..episodes * p).map(|_| rng.random_range(-5.0..5.0)).collect();

    let mut obs = [0.0; 6];
    let mut act = [0.0; 3];

    // Checksum of every observation bit of the closed-loop runs: optimisations must keep it.
    let mut sum = 0u64;
    for i in 0..episodes {
        let pr = &params[i * p..(i + 1) * p];
        let mut ep = env.episode();
        ep.reset(&mut obs);
        loop {
            ctrl.act(pr, &obs, &mut act);
            let done = ep.step(&act, &mut obs);
            for x in obs {
                sum = sum.rotate_left(5) ^ x.to_bits();
            }
            if done {
                break;
            }
        }
    }
    println!("checksum {sum:016x} ({episodes} episodes)");

    for round in 0..3 {
        // Closed loop, controller included.
        let (t0, c0) = (Instant::now(), cpu_ns());
        let mut steps = 0usize;
        let mut contact_steps = 0usize;
        for i in 0..episodes {
            let pr = &params[i * p..(i + 1) * p];
            let mut ep = env.episode();
            ep.reset(&mut obs);
            loop {
                ctrl.act(pr, &obs, &mut act);
                steps += 1;
                if ep.step(&act, &mut obs) {
                    break;
                }
            }
        }
        let (dt, ct) = since(t0, c0);
        // Physics only, constant action.
        let (t1, c1) = (Instant::now(), cpu_ns());
        let mut psteps = 0usize;
        for i in 0..episodes {
            let mut ep = env.episode();
            ep.reset(&mut obs);
            let a = [params[i * p], params[i * p + 1] / 5.0, params[i * p + 2] / 5.0];
            loop {
                psteps += 1;
                if ep.step(&a, &mut obs) {
                    break;
                }
            }
        }
        let (_, dt1) = since(t1, c1);
        // Controller only.
        let (t2, c2) = (Instant::now(), cpu_ns());
        let mut s = 0.0;
        for i in 0..episodes {
            let pr = &params[i * p..(i + 1) * p];
            for t in 0..300 {
                obs[0] = t as f64 * 1e-3;
                ctrl.act(pr, &obs, &mut act);
                s += act[0];
            }
        }
        let (_, dt2) = since(t2, c2);
        contact_steps += (s == 1e300) as usize;
        println!(
            "round {round}: closed loop {:.0} env steps/s on-CPU ({:.0} ns/step; wall clock {:.0}/s, {steps} steps); \
             physics only {:.0} steps/s ({:.0} ns); controller only {:.0} ns/act{}",
            steps as f64 / ct,
            ct * 1e9 / steps as f64,
            steps as f64 / dt,
            psteps as f64 / dt1,
            dt1 * 1e9 / psteps as f64,
            dt2 * 1e9 / (episodes * 300) as f64,
            if contact_steps > 0 { "!" } else { "" }
        );
    }
}
