//! The bf16 matmul path (`model.precision = "bf16"`) on every bf16 kernel this CPU has: one
//! member's forward and backward pass against f32, training and rollouts bit-identical on 1 and
//! 2 threads, and training that learns as well as f32.
//!
//! One test function walks the paths in turn: the path is chosen process-wide
//! (`kernels::bf16::force_path`), so the tests of this file must not run it concurrently.

use mbns::data::Transitions;
use mbns::model::kernels::bf16::{self, Bf16Path};
use mbns::model::network::{
    Arch, Bf16Work, Ensemble, LogStdBounds, MemberWork, backward_member, forward_member, gaussian_nll,
};
use mbns::model::{Precision, Propagation, RolloutSpec, TrainConfig, rollout};
use mbns::policy::Controller;
use mbns::rng::{rng, task_rng};
use rand::RngExt;

/// `|a - b| / |b|` over whole vectors.
fn rel(a: &[f32], b: &[f32]) -> f64 {
    let d: f64 = a
        .iter()
        .zip(b)
        .map(|(x, y)| (*x as f64 - *y as f64).powi(2))
        .sum();
    let n: f64 = b.iter().map(|y| (*y as f64).powi(2)).sum();
    (d / n).sqrt()
}

/// Output, parameter gradient and input gradient of one member on `work`.
fn pass(
    net: &Ensemble,
    x: &[f32],
    y: &[f32],
    n: usize,
    mut work: MemberWork,
) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let b = LogStdBounds { max: 1.0, min: -1.0 };
    let d = net.arch.out_dim / 2;
    forward_member(&net.layout, &net.params, x, n, &mut work);
    gaussian_nll(b, &work.out, y, n, d, 1.0 / n as f32, Some(&mut work.g_out));
    let mut grad = vec![0.0f32; net.arch.member_len()];
    let mut gx = vec![0.0f32; n * net.arch.in_dim];
    backward_member(
        &net.layout,
        &net.params,
        x,
        n,
        &mut work,
        &mut grad,
        Some(&mut gx),
    );
    (work.out[..n * net.arch.out_dim].to_vec(), grad, gx)
}

fn member_pass_against_f32(path: Bf16Path) {
    // Unpadded shapes everywhere (rows, inputs, widths, outputs).
    let arch = Arch {
        members: 1,
        in_dim: 42,
        hidden: vec![100, 70],
        out_dim: 44,
    };
    let n = 75;
    let net = Ensemble::init(arch.clone(), &mut [task_rng(3, 0)]);
    let mut r = rng(4);
    let x: Vec<f32> = (0..n * arch.in_dim)
        .map(|_| r.random_range(-2.0f32..2.0))
        .collect();
    let y: Vec<f32> = (0..n * 22).map(|_| r.random_range(-2.0f32..2.0)).collect();
    let (o32, g32, x32) = pass(&net, &x, &y, n, MemberWork::new(&arch, n));
    let work = MemberWork {
        precision: Precision::Bf16,
        bf: Bf16Work::with_path(path),
        ..MemberWork::new(&arch, n)
    };
    let (o16, g16, x16) = pass(&net, &x, &y, n, work);
    // bf16 keeps 8 bits of mantissa (2^-9 relative per operand); sums over rows with
    // cancellation, and gradients carried down through the layers, amplify that.
    let mut errs = vec![("output".to_string(), rel(&o16, &o32), 1e-2)];
    for (li, l) in net.layout.iter().enumerate() {
        let (w, b) = (l.w..l.b, l.b..l.end());
        errs.push((format!("layer {li} dW"), rel(&g16[w.clone()], &g32[w]), 0.1));
        errs.push((format!("layer {li} db"), rel(&g16[b.clone()], &g32[b]), 0.1));
    }
    errs.push(("input gradient".into(), rel(&x16, &x32), 0.1));
    eprintln!("{path:?} relative errors against f32: {errs:?}");
    for (what, e, tol) in &errs {
        assert!(e < tol, "{path:?} {what}: {e}");
    }
    // The portable path and this one see the same bf16 operands: they differ only in the order
    // of f32 additions.
    let work = MemberWork {
        precision: Precision::Bf16,
        bf: Bf16Work::with_path(Bf16Path::Portable),
        ..MemberWork::new(&arch, n)
    };
    let (op, gp, xp) = pass(&net, &x, &y, n, work);
    assert!(
        rel(&o16, &op) < 1e-5 && rel(&g16, &gp) < 1e-4 && rel(&x16, &xp) < 1e-4,
        "{path:?} vs portable"
    );
}

const O: usize = 3;
const A: usize = 2;

/// Random-action episodes of s' = s + 0.1 tanh(M s + B a).
fn data(episodes: usize, len: usize, seed: u64) -> Transitions {
    let m = [[-0.5, 0.8, 0.0], [0.3, -0.4, 0.6], [0.0, -0.7, -0.2]];
    let b = [[1.0, 0.0], [0.5, -1.0], [0.0, 0.8]];
    let mut t = Transitions::new(O, A);
    let mut r = rng(seed);
    for ep in 0..episodes {
        let mut s: Vec<f64> = (0..O).map(|_| r.random_range(-1.0..1.0)).collect();
        let mut a = vec![0.0; A];
        for k in 0..len {
            if k % 5 == 0 {
                a.iter_mut().for_each(|x| *x = r.random_range(-1.0..1.0));
            }
            let nx: Vec<f64> = (0..O)
                .map(|i| {
                    let z: f64 = (0..O).map(|j| m[i][j] * s[j]).sum::<f64>()
                        + (0..A).map(|j| b[i][j] * a[j]).sum::<f64>();
                    s[i] + 0.1 * z.tanh()
                })
                .collect();
            t.obs.extend_from_slice(&s);
            t.act.extend_from_slice(&a);
            t.next_obs.extend_from_slice(&nx);
            t.episode.push(ep as u64);
            s = nx;
        }
        t.lengths.push(len as u64);
    }
    t
}

fn config(precision: Precision, epochs: usize) -> TrainConfig {
    TrainConfig {
        members: 3,
        hidden: vec![64, 64],
        batch_size: 128,
        max_epochs: Some(epochs),
        precision,
        ..Default::default()
    }
}

fn train_and_roll(
    d: &Transitions,
    cfg: &TrainConfig,
    threads: usize,
) -> (mbns::model::EnsembleModel, Vec<f64>) {
    let cfg = cfg.clone().check().unwrap();
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    pool.install(|| {
        let m = mbns::model::train(d, "synthetic", &cfg, 5, None, &mut |_| {}).unwrap();
        let ctrl = Controller::new(O, A);
        let mut r = rng(8);
        // More rows than one rollout chunk holds, and not a multiple of the kernels' padding.
        let np = 300;
        let params: Vec<f64> = (0..np * ctrl.n_params())
            .map(|_| r.random_range(-5.0..5.0))
            .collect();
        let init: Vec<f64> = (0..np * O).map(|_| r.random_range(-1.0..1.0)).collect();
        let mut fin = vec![0.0; np * O];
        for mode in [Propagation::Mean, Propagation::Sample] {
            let spec = RolloutSpec::new(&ctrl, &params, &init, 20).with_mode(mode, 4);
            rollout(&m, &spec, &mut fin, None);
        }
        (m, fin)
    })
}

#[test]
fn every_bf16_path_matches_f32_and_is_deterministic() {
    let d = data(8, 50, 2);
    for path in bf16::paths() {
        eprintln!("path {path:?}");
        member_pass_against_f32(path);
        bf16::force_path(Some(path));
        let cfg = config(Precision::Bf16, 3);
        let (m1, f1) = train_and_roll(&d, &cfg, 1);
        let (m2, f2) = train_and_roll(&d, &cfg, 2);
        assert!(m1.net.params == m2.net.params, "{path:?}: weights differ");
        assert_eq!(m1.summary, m2.summary);
        assert_eq!(
            m1.summary.kernel,
            path.name(),
            "the summary names the path it trained on"
        );
        assert_eq!(f1, f2, "{path:?}: rollouts differ");
        assert!(f1.iter().all(|v| v.is_finite()));
    }
    bf16::force_path(None);
    // The fastest path learns about as well as f32.
    let d = data(20, 100, 3);
    let (m16, _) = train_and_roll(&d, &config(Precision::Bf16, 30), 2);
    let (m32, _) = train_and_roll(&d, &config(Precision::F32, 30), 2);
    let (h16, h32) = (m16.summary.holdout_loss, m32.summary.holdout_loss);
    eprintln!("holdout loss bf16 {h16} f32 {h32}");
    assert!(h16 < h32 + 0.1 * h32.abs().max(1.0), "bf16 {h16} vs f32 {h32}");
    // The model file keeps the precision.
    assert_eq!(m16.config.precision, Precision::Bf16);
}
