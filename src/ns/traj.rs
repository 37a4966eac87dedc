//! Row operations on [`Trajectories`] batches: copying selected rows between batches.

use crate::policy::Trajectories;

/// A batch with no rows and the shape of `like`.
pub fn empty_like(like: &Trajectories) -> Trajectories {
    Trajectories {
        n: 0,
        horizon: like.horizon,
        obs_dim: like.obs_dim,
        act_dim: like.act_dim,
        n_params: like.n_params,
        bd_dim: like.bd_dim,
        states: vec![],
        actions: vec![],
        lengths: vec![],
        params: vec![],
        bd: vec![],
    }
}

/// Reserves room for `n` more rows in `t`.
pub fn reserve(t: &mut Trajectories, n: usize) {
    t.states.reserve(n * (t.horizon + 1) * t.obs_dim);
    t.actions.reserve(n * t.horizon * t.act_dim);
    t.lengths.reserve(n);
    t.params.reserve(n * t.n_params);
    t.bd.reserve(n * t.bd_dim);
}

/// Appends rows `rows` of `src` to `dst`, in that order.
///
/// # Panics
/// If the shapes of `dst` and `src` differ (an internal bug).
#[track_caller]
pub fn append_rows(dst: &mut Trajectories, src: &Trajectories, rows: &[usize]) {
    assert_eq!(
        (dst.horizon, dst.obs_dim, dst.act_dim, dst.n_params, dst.bd_dim),
        (src.horizon, src.obs_dim, src.act_dim, src.n_params, src.bd_dim),
        "trajectory shapes differ"
    );
    reserve(dst, rows.len());
    for &i in rows {
        dst.states.extend_from_slice(src.states_of(i));
        dst.actions.extend_from_slice(src.actions_of(i));
        dst.lengths.push(src.lengths[i]);
        dst.params.extend_from_slice(src.params_of(i));
        dst.bd.extend_from_slice(src.bd_of(i));
    }
    dst.n += rows.len();
}

/// The rows picked from two batches: `(0, i)` is row `i` of `a`, `(1, i)` row `i` of `b`.
pub fn gather2(a: &Trajectories, b: &Trajectories, picks: &[(u8, usize)]) -> Trajectories {
    let mut out = empty_like(a);
    gather2_into(&mut out, a, b, picks);
    out
}

/// As [`gather2`], into `out` (cleared first, its allocations reused).
pub fn gather2_into(out: &mut Trajectories, a: &Trajectories, b: &Trajectories, picks: &[(u8, usize)]) {
    out.n = 0;
    out.states.clear();
    out.actions.clear();
    out.lengths.clear();
    out.params.clear();
    out.bd.clear();
    out.horizon = a.horizon;
    out.obs_dim = a.obs_dim;
    out.act_dim = a.act_dim;
    out.n_params = a.n_params;
    out.bd_dim = a.bd_dim;
    reserve(out, picks.len());
    for &(which, i) in picks {
        append_rows(out, if which == 0 { a } else { b }, &[i]);
    }
}
