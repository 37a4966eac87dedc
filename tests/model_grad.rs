//! Hand-written backward pass against central finite differences of an f64 reference forward
//! pass, for every parameter tensor and the input.

use mbns::model::network::{
    Arch, Ensemble, LogStdBounds, MemberWork, backward_member, forward_member, gaussian_nll,
};
use rand::RngExt;

/// f64 reference of one member's loss `sum_rows sum_dims (mu-y)^2 e^{-2 ls} + 2 ls`, times `scale`.
fn loss_ref(arch: &Arch, p: &[f64], x: &[f64], y: &[f64], n: usize, b: LogStdBounds, scale: f64) -> f64 {
    let sp = |z: f64| z.max(0.0) + (-z.abs()).exp().ln_1p();
    let layout = arch.layout();
    let mut a: Vec<f64> = x.to_vec();
    let mut width = arch.in_dim;
    for (li, l) in layout.iter().enumerate() {
        let mut z = vec![0.0; n * l.fan_out];
        for r in 0..n {
            for o in 0..l.fan_out {
                let mut s = p[l.b + o];
                for i in 0..l.fan_in {
                    s += a[r * width + i] * p[l.w + i * l.fan_out + o];
                }
                z[r * l.fan_out + o] = if li + 1 < layout.len() { s.max(0.0) } else { s };
            }
        }
        a = z;
        width = l.fan_out;
    }
    let d = arch.out_dim / 2;
    let (max, min) = (b.max as f64, b.min as f64);
    let mut total = 0.0;
    for r in 0..n {
        for j in 0..d {
            let mu = a[r * 2 * d + j];
            let ls = max - sp(max - a[r * 2 * d + d + j]);
            let ls = min + sp(ls - min);
            total += (mu - y[r * d + j]).powi(2) * (-2.0 * ls).exp() + 2.0 * ls;
        }
    }
    total * scale
}

#[test]
fn backward_matches_finite_differences() {
    let arch = Arch {
        members: 1,
        in_dim: 4,
        hidden: vec![7, 6],
        out_dim: 6,
    };
    let b = LogStdBounds { max: 1.0, min: -1.0 };
    let (n, d) = (5, 3);
    let mut rngs = vec![mbns::rng::task_rng(11, 0)];
    let mut net = Ensemble::init(arch.clone(), &mut rngs);
    let mut rng = mbns::rng::rng(12);
    // Non-zero biases and larger weights so that both ReLU sides and both log-std bounds matter.
    for w in &mut net.params {
        *w = *w * 3.0 + rng.random_range(-0.3f32..0.3);
    }
    let x: Vec<f32> = (0..n * arch.in_dim)
        .map(|_| rng.random_range(-2.0f32..2.0))
        .collect();
    let y: Vec<f32> = (0..n * d).map(|_| rng.random_range(-2.0f32..2.0)).collect();
    let scale = 1.0 / n as f32;

    let mut work = MemberWork::new(&arch, n);
    forward_member(&net.layout, &net.params, &x, n, &mut work);
    let loss = gaussian_nll(b, &work.out, &y, n, d, scale, Some(&mut work.g_out)) * scale as f64;
    let mut grad = vec![0.0f32; arch.member_len()];
    let mut gx = vec![0.0f32; n * arch.in_dim];
    backward_member(
        &net.layout,
        &net.params,
        &x,
        n,
        &mut work,
        &mut grad,
        Some(&mut gx),
    );

    let p64: Vec<f64> = net.params.iter().map(|&v| v as f64).collect();
    let x64: Vec<f64> = x.iter().map(|&v| v as f64).collect();
    let y64: Vec<f64> = y.iter().map(|&v| v as f64).collect();
    let l_ref = loss_ref(&arch, &p64, &x64, &y64, n, b, scale as f64);
    assert!(
        (loss - l_ref).abs() < 1e-5 * l_ref.abs().max(1.0),
        "forward {loss} vs {l_ref}"
    );

    let h = 1e-6;
    let check = |name: &str, analytic: &[f32], fd: &dyn Fn(usize) -> f64| {
        let mut worst = 0.0f64;
        for (k, &g) in analytic.iter().enumerate() {
            let num = fd(k);
            let err = (g as f64 - num).abs() / (num.abs().max(1e-2));
            worst = worst.max(err);
            assert!(err < 2e-3, "{name}[{k}]: analytic {g} vs numeric {num}");
        }
        eprintln!("{name}: worst relative error {worst:.2e}");
    };
    for (li, l) in net.layout.iter().enumerate() {
        for (tensor, range) in [("W", l.w..l.b), ("b", l.b..l.end())] {
            let fd = |k: usize| {
                let mut p = p64.clone();
                p[range.start + k] += h;
                let up = loss_ref(&arch, &p, &x64, &y64, n, b, scale as f64);
                p[range.start + k] -= 2.0 * h;
                let dn = loss_ref(&arch, &p, &x64, &y64, n, b, scale as f64);
                (up - dn) / (2.0 * h)
            };
            check(&format!("layer {li} {tensor}"), &grad[range.clone()], &fd);
        }
    }
    let fd = |k: usize| {
        let mut xx = x64.clone();
        xx[k] += h;
        let up = loss_ref(&arch, &p64, &xx, &y64, n, b, scale as f64);
        xx[k] -= 2.0 * h;
        let dn = loss_ref(&arch, &p64, &xx, &y64, n, b, scale as f64);
        (up - dn) / (2.0 * h)
    };
    check("input", &gx, &fd);
}
