#!/usr/bin/env python3
"""Lower bound on the multiply-add work of a sweep, from its results.csv.

The study's protocol fixes the work of every cell: the ensemble (members x [hidden...]) trains
ceil(n_train / 512) batches of 512 per member per epoch, plus a forward pass over the holdout set
each epoch; the prediction errors step every test start state through every member. So a
grid's FLOP count follows from each cell's transitions, epochs and error counts, whatever the
code. Divided by a CPU's measured peak (`mbns bench peak`), it gives the shortest wall time any
implementation could reach at that precision.

Counted: the kept training attempt only (earlier attempts of the retrain rule add more), the
matmuls only (no Adam, activations or physics). So the figures are lower bounds.

    python3 tools/grid_flops.py experiments/results/paper/results.csv --gflops 80.7
"""
import argparse
import csv
import math
from collections import defaultdict

# (obs_dim, act_dim) of each environment (src/env).
DIMS = {
    "ball_in_cup": (6, 3),
    "redundant_arm": (22, 20),
    "redundant_arm_no_walls": (22, 20),
}


def layer_dims(obs, act, hidden):
    widths = [obs + act] + hidden + [2 * obs]
    return list(zip(widths[:-1], widths[1:]))


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("results", help="a sweep's results.csv (from `mbns report`)")
    ap.add_argument("--gflops", type=float, help="the CPU's peak (GFLOP/s, all threads)")
    ap.add_argument("--members", type=int, default=4)
    ap.add_argument("--hidden", default="500,500")
    ap.add_argument("--batch", type=int, default=512)
    ap.add_argument("--trajectories", type=int, default=50, help="test trajectories per cell")
    ap.add_argument("--repetition", help="also print this repetition's share of the work (to extrapolate from a sample)")
    a = ap.parse_args()
    hidden = [int(h) for h in a.hidden.split(",")]

    cells = defaultdict(dict)
    for r in csv.DictReader(open(a.results)):
        cells[r["cell"]][r["horizon"]] = r
    train = defaultdict(float)
    evals = defaultdict(float)
    share = 0.0
    for rows in cells.values():
        r = next(iter(rows.values()))
        obs, act = DIMS[r["env"]]
        dims = layer_dims(obs, act, hidden)
        macs = sum(i * o for i, o in dims)
        # Forward 2·MACs; backward: weight gradients 2·MACs, input gradients 2·MACs except the
        # first layer's (training skips them).
        step = a.members * (6 * macs - 2 * dims[0][0] * dims[0][1])
        fwd = a.members * 2 * macs
        n = int(r["transitions"])
        epochs = int(r["train_epochs"])
        n_train = max(n * 9 // 10, n - 8092)
        per_epoch = math.ceil(n_train / a.batch) * a.batch * step + (n - n_train) * fwd
        train[r["env"]] += epochs * per_epoch
        cell = epochs * per_epoch
        # The batched prediction errors: from s_0 the whole trajectory; from every other start
        # the longest horizon that fits (20, or 1 near the end).
        if "1" in rows and "20" in rows:
            # `count` counts per-dimension absolute errors.
            c1, c20 = int(rows["1"]["count"]) // obs, int(rows["20"]["count"]) // obs
            k = a.trajectories
            evals[r["env"]] += (c1 + 20 * (c20 - k) + 19 * k) * fwd
            cell += (c1 + 20 * (c20 - k) + 19 * k) * fwd
        if r["repetition"] == a.repetition:
            share += cell
    tt, te = sum(train.values()), sum(evals.values())
    print(f"{len(cells)} cells")
    for env in sorted(train):
        print(f"  {env:24} training {train[env] / 1e12:8.1f} TFLOP   errors {evals[env] / 1e12:6.1f} TFLOP")
    print(f"  {'total':24} training {tt / 1e12:8.1f} TFLOP   errors {te / 1e12:6.1f} TFLOP")
    if a.repetition is not None:
        print(f"repetition {a.repetition}: {share / (tt + te):.4f} of the work")
    if a.gflops:
        s = (tt + te) / (a.gflops * 1e9)
        print(f"at {a.gflops} GFLOP/s: at least {s:.0f} s = {s / 60:.1f} min wall")


if __name__ == "__main__":
    import sys

    def fail(msg):
        print(f"grid_flops: {msg}", file=sys.stderr)
        sys.exit(2)

    try:
        main()
    except OSError as e:
        fail(e)
    except KeyError as e:
        fail(f"not a sweep's results.csv (from `mbns report`), or an environment it does not know: {e}")
    except ValueError as e:
        fail(f"not a sweep's results.csv (from `mbns report`): {e}")
