//! Sweeps (`mbns sweep CONFIG.toml`): a grid of independent, seeded runs comparing initializers.
//!
//! A sweep file is a run configuration ([`RunConfig`], the base of every cell) plus a `[sweep]`
//! table:
//!
//! ```toml
//! seed = 0                      # base seed
//! [model]
//! hidden = [500, 500]
//! [sweep]
//! envs = ["redundant_arm"]
//! inits = ["random-actions", "random-policies", "rarph"]
//! episodes = [5, 10, 15, 20]    # budgets
//! repetitions = 10              # a count
//! full_loop = false             # true: the whole `mbns run` loop per cell
//! keep_checkpoints = false      # true: keep finished cells' run/checkpoints/
//! bins = 40                     # histogram bins of the stored data summaries
//! "model.hidden" = [[200, 200], [500, 500]]   # any other config key: a list of values
//! [sweep.test]
//! n = 50                        # test trajectories per environment
//! generations = 100             # NS generations on the real environment
//! redundant_arm = "mine.npz"    # or: a user's file for an environment
//! ```
//!
//! `methods` (default `["model"]`) lists the ways of spending real evaluations: method names
//! (`"model"`, `"real-ns"`, `"random-policies"`, `"random-actions"`) or tables `{ name = "ns-10-20",
//! method = "real-ns", set = { "ns.mu" = 10, "ns.lambda" = 20, "loop.real_budget" = 10000 } }`
//! whose `set` keys apply to that entry's cells only (checked like `--set`). Cells are numbered
//! entry by entry. A model-free entry gives one cell per environment × repetition (`[init]`, the
//! episodes axis and the other swept keys do not apply to it), always the whole run; repetition
//! `r` of every entry is paired with repetition `r` of the others (the report's efficiency ratio).
//!
//! A model entry's cells are the product `envs × inits × episodes × <other keys, in key order> ×
//! repetitions`,
//! numbered in that order (the last varies fastest). A cell's seed is
//! `derive_seed(seed, fnv1a(coordinates))` where the coordinates are the cell's values written
//! out (`env=..;init=..;episodes=..;rep=..;key=value..`): adding a value to a list does not
//! reseed the other cells, but adding a new swept key does (its value joins every cell's
//! coordinates).
//!
//! Each cell gathers its initializer's data with `derive_seed(cell seed, 1)`, trains with
//! `derive_seed(derive_seed(cell seed, 2), 0)` — the streams `mbns run` uses for its bootstrap,
//! so a full-loop cell starts from the same model — and measures the study's prediction errors
//! on the environment's shared test trajectories. Results go to `DIR/cells/<id>/result.json`,
//! written atomically; a rerun skips cells whose result exists with the same identity. The
//! plain `"model"` entry keeps the coordinates and ids above, so a sweep without `methods` has
//! the cells (and `results.csv`) it had before `methods` existed.

mod cell;
mod exec;
mod grid;
mod results;
mod slurm;
mod spec;
mod test_traj;

pub use cell::{real_curve, run_cell};
pub use exec::{QuietSweep, Shard, SweepOutcome, SweepProgress, run};
pub use grid::{Cell, cell_identity, fnv1a, value_text};
pub use results::{
    CellResult, DataHistograms, HorizonResult, LoopResult, MethodInfo, SweepInfo, info, read_result,
    result_path,
};
pub use slurm::slurm_script;
pub use spec::{MethodEntry, Sweep, TestSpec};
pub use test_traj::{farthest_points, make_test_trajectories, test_set, test_spec, user_test_set};
