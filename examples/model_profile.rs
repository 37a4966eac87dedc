//! Where one member's training step goes, single-threaded, in wall time (run it on a quiet
//! machine): `cargo run --release --example model_profile`. The whole step with Adam is
//! `mbns bench train`.
use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};
use mbns::model::TrainConfig;
use mbns::model::network::{Ensemble, MemberWork, backward_member, forward_member, gaussian_nll};

fn time(reps: usize, mut f: impl FnMut()) -> f64 {
    f();
    let t0 = std::time::Instant::now();
    for _ in 0..reps {
        f();
    }
    t0.elapsed().as_secs_f64() * 1e3 / reps as f64
}

fn mm(m: usize, n: usize, k: usize, ta: bool) -> f64 {
    let a = vec![0.5f32; m * k];
    let b = vec![0.25f32; k * n];
    let mut c = vec![0.0f32; m * n];
    time(20, || {
        let av = if ta {
            MatRef::from_row_major_slice(&a, k, m).transpose()
        } else {
            MatRef::from_row_major_slice(&a, m, k)
        };
        matmul(
            MatMut::from_row_major_slice_mut(&mut c, m, n),
            Accum::Replace,
            av,
            MatRef::from_row_major_slice(&b, k, n),
            1.0f32,
            Par::Seq,
        );
    })
}

/// dW^T = G^T A written as a column-major (out × in) view of a row-major (in × out) buffer.
fn mm_t(in_: usize, out: usize, k: usize) -> f64 {
    let a = vec![0.5f32; k * in_];
    let g = vec![0.25f32; k * out];
    let mut c = vec![0.0f32; in_ * out];
    time(20, || {
        matmul(
            MatMut::from_column_major_slice_mut(&mut c, out, in_),
            Accum::Replace,
            MatRef::from_row_major_slice(&g, k, out).transpose(),
            MatRef::from_row_major_slice(&a, k, in_),
            1.0f32,
            Par::Seq,
        );
    })
}

fn main() {
    let cfg = TrainConfig {
        members: 1,
        ..Default::default()
    };
    let arch = cfg.arch(22, 20);
    let net = Ensemble::init(arch.clone(), &mut [mbns::rng::task_rng(0, 0)]);
    let n = 512;
    let x: Vec<f32> = (0..n * 42)
        .map(|i| ((i * 7919) % 1000) as f32 / 500.0 - 1.0)
        .collect();
    let y: Vec<f32> = (0..n * 22)
        .map(|i| ((i * 104729) % 1000) as f32 / 500.0 - 1.0)
        .collect();
    let mut w = MemberWork::new(&arch, n);
    let mut grad = vec![0.0; arch.member_len()];
    let b = cfg.bounds();
    let fwd = time(50, || forward_member(&net.layout, &net.params, &x, n, &mut w));
    let loss = time(50, || {
        gaussian_nll(b, &w.out, &y, n, 22, 1.0, Some(&mut w.g_out));
    });
    let bwd = time(50, || {
        backward_member(&net.layout, &net.params, &x, n, &mut w, &mut grad, None)
    });
    let mms = [
        ("fwd 512x500x42", mm(512, 500, 42, false)),
        ("fwd 512x500x500", mm(512, 500, 500, false)),
        ("fwd 512x44x500", mm(512, 44, 500, false)),
        ("dW 42x500 (k512)", mm(42, 500, 512, true)),
        ("dW 500x500 (k512)", mm(500, 500, 512, true)),
        ("dW 500x44 (k512)", mm(500, 44, 512, true)),
        ("dW^T 500x500 (k512)", mm_t(500, 500, 512)),
        ("dW^T 42x500 (k512)", mm_t(42, 500, 512)),
        ("dA 512x500x44", mm(512, 500, 44, false)),
        ("dA 512x500x500", mm(512, 500, 500, false)),
    ];
    let mm_total: f64 = mms.iter().filter(|m| !m.0.contains("^T")).map(|m| m.1).sum();
    let pass = fwd + loss + bwd;
    println!("one member, batch 512, wall ms (single thread):");
    println!("  forward {fwd:.3}  loss+grad {loss:.3}  backward {bwd:.3}  together {pass:.3}");
    for (name, t) in &mms {
        println!("  matmul {name:20} {t:.3} ms");
    }
    println!(
        "  matmuls alone {mm_total:.3} ms = {:.0}% of forward + loss + backward",
        100.0 * mm_total / pass
    );
}
