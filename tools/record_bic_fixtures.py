#!/usr/bin/env python3
"""Record MuJoCo reference trajectories of the 3D ball in cup, as test fixtures for the Rust port.

The Rust test `tests/ball_in_cup_mujoco.rs` replays every trajectory recorded here on the native
port (`src/env/ball_in_cup.rs`) and compares the observations. CI never runs this script: the
fixtures it writes are committed.

Rerun (from the repository root, with network access for pip the first time):

    python3 -m venv tools/.venv
    tools/.venv/bin/pip install mujoco numpy
    tools/.venv/bin/python tools/record_bic_fixtures.py

It loads `tools/ball_in_cup_3d.xml` (the study's model for a current MuJoCo, cup mass set to 0.25
explicitly) and writes, overwriting:

    tests/fixtures/bic_policies.npz   closed-loop random controllers (params U[-5, 5]^213)
    tests/fixtures/bic_actions.npz    random-action sequences (U[-1, 1]^3, each held 5 steps)
    tests/fixtures/bic_multicontact.npz  physics-level runs with up to 6 simultaneous contacts
                                      (arrays described in `multicontact`)

(`--only policies|actions|multicontact` records one of them; the climb for the random actions
takes the longest; the whole script ran in about ten minutes here.)

`--seed S` offsets every PCG64 seed below by S * 10_000_000, so a new seed draws controllers and
actions nobody chose; with `--out DIR` and a larger `--per-outcome`, the ignored Rust test checks
that set: `MBNS_BIC_FIXTURES=DIR cargo test --release --test ball_in_cup_mujoco -- --ignored`.

The observation is read as the study's environment read it: `site_xpos`/`xpos` right after
`mj_step`, without refreshing the kinematics. MuJoCo computes them at the start of `mj_step`,
before integrating, so after an env step (two `mj_step`s) the observed positions are those after
the first substep, the velocities those after the second. The reset observation is taken after
`mj_forward` (current). Termination and the descriptor read this observation.

The first two files hold N trajectories each, covering three outcomes, in this order: no
contact with the cup ("free"), contact without catch ("contact"), caught (early termination,
with or without touching the cup first); `--per-outcome` sets how many of each (default 2 2 2).
- Controllers: the first candidates of each outcome in seed order, params drawn with
  `np.random.Generator(PCG64(seed))`, seed = 0, 1, 2, ... (plus the `--seed` offset; about
  1 in 100 touches the cup).
- Random actions: the contact-free ones are plain draws (PCG64(1_000_000 + seed)). Random
  actions held 5 steps essentially never reach the cup (none in 20000 draws, counted with the
  Rust port), so the others come from a hill climb over one held-action sequence per seed
  (PCG64(2_000_000 + seed), see `climb`): every sequence is still made of uniform actions held
  5 steps; the climb only selects which ones to keep.

Arrays (NaN-padded after the last step reached, as `mbns rollout` writes):

    obs        (N, 301, 6)  observation after each env step (read as above), reset observation first
    actions    (N, 300, 3)  the (clipped) action applied at each env step
    lengths    (N,)         env steps taken (< 300 means caught)
    qpos, qvel (N, 301, 6)  MuJoCo state after each env step
    ncon, nefc, niter (N, 600)  contacts, constraint rows and Newton iterations of each mj_step
                            (-1 after the end)
    seeds      (N,)         the PCG64 seed of the trajectory's candidate (or climb)
    params     (N, 213)     controller parameters (bic_policies.npz only)
    mujoco_version          the MuJoCo version that recorded the file

Selection is deterministic (fixed seeds, first candidates of each outcome in seed order), so a
rerun with the same MuJoCo version reproduces the files bit for bit.

The controller is the study's network (environments.md, "Controller"): sigmoid, sigmoid, tanh,
computed with Python floats and `math.exp`/`math.tanh` in exactly the summation order of the
Rust `Controller::act`, so the closed loop sees the same actions up to the libm (both use the
system's).
"""

import argparse
import math
import os
import sys

import mujoco
import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
XML = os.path.join(HERE, "ball_in_cup_3d.xml")
OUT = os.path.join(HERE, "..", "tests", "fixtures")

HORIZON = 300
FRAME_SKIP = 2
OBS, ACT, HID = 6, 3, 10
NPARAMS = OBS * HID + HID * HID + HID * ACT + HID + HID + ACT  # 213
CATCH = 0.042
HOLD = 5  # random actions: each held this many env steps


def sigmoid(x):
    return 1.0 / (1.0 + math.exp(-x))


def act(p, obs):
    """Controller::act, same layout and summation order (p: list of 213 floats)."""
    w0, w1, w2 = 0, OBS * HID, OBS * HID + HID * HID
    b0 = w2 + HID * ACT
    b1, b2 = b0 + HID, b0 + 2 * HID
    h1 = []
    for j in range(HID):
        s = 0.0
        for i in range(OBS):
            s += obs[i] * p[w0 + i * HID + j]
        h1.append(sigmoid(s + p[b0 + j]))
    h2 = []
    for j in range(HID):
        s = 0.0
        for i in range(HID):
            s += h1[i] * p[w1 + i * HID + j]
        h2.append(sigmoid(s + p[b1 + j]))
    out = []
    for j in range(ACT):
        s = 0.0
        for i in range(HID):
            s += h2[i] * p[w2 + i * ACT + j]
        out.append(math.tanh(s + p[b2 + j]))
    return out


class Sim:
    def __init__(self):
        self.m = mujoco.MjModel.from_xml_path(XML)
        assert abs(self.m.body_mass[1] - 0.25) < 1e-15, "cup mass must be 0.25"
        self.d = mujoco.MjData(self.m)
        self.target = mujoco.mj_name2id(self.m, mujoco.mjtObj.mjOBJ_SITE, "target")
        self.ball = mujoco.mj_name2id(self.m, mujoco.mjtObj.mjOBJ_BODY, "ball")

    def obs(self):
        """Target minus ball position, cup minus ball velocity, read as the study read them: the
        positions from `site_xpos`/`xpos` as they stand (no `mj_kinematics` first). Right after
        `mj_step` they are the kinematics MuJoCo computed at the start of that step, i.e. the
        state before the last substep; the velocities are current."""
        d = self.d
        rel = d.site_xpos[self.target] - d.xpos[self.ball]
        vel = d.qvel[0:3] - d.qvel[3:6]
        return [float(x) for x in rel] + [float(x) for x in vel]

    def run(self, policy):
        """One episode; policy(t, obs) -> 3 floats. Returns a dict of padded arrays."""
        m, d = self.m, self.d
        mujoco.mj_resetData(m, d)
        mujoco.mj_forward(m, d)  # the study's reset: the reset observation is current
        obs = np.full((HORIZON + 1, OBS), np.nan)
        actions = np.full((HORIZON, ACT), np.nan)
        qpos = np.full((HORIZON + 1, 6), np.nan)
        qvel = np.full((HORIZON + 1, 6), np.nan)
        ncon = np.full(HORIZON * FRAME_SKIP, -1, dtype=np.int16)
        nefc = np.full(HORIZON * FRAME_SKIP, -1, dtype=np.int16)
        niter = np.full(HORIZON * FRAME_SKIP, -1, dtype=np.int16)
        o = self.obs()
        obs[0], qpos[0], qvel[0] = o, d.qpos, d.qvel
        length = HORIZON
        for t in range(HORIZON):
            a = [min(1.0, max(-1.0, x)) for x in policy(t, o)]
            actions[t] = a
            d.ctrl[:] = a
            for k in range(FRAME_SKIP):
                mujoco.mj_step(m, d)
                j = t * FRAME_SKIP + k
                ncon[j], nefc[j], niter[j] = d.ncon, d.nefc, d.solver_niter[0]
            o = self.obs()
            obs[t + 1], qpos[t + 1], qvel[t + 1] = o, d.qpos, d.qvel
            if all(abs(x) < CATCH for x in o[:3]):
                length = t + 1
                break
        return dict(obs=obs, actions=actions, qpos=qpos, qvel=qvel, ncon=ncon, nefc=nefc,
                    niter=niter, length=length)


def outcome(tr):
    if tr["length"] < HORIZON:
        return "caught"
    return "contact" if (tr["ncon"] > 0).any() else "free"


KINDS = ["free", "contact", "caught"]


def report(label, seed, tr):
    print(f"{label}: seed {seed} -> {outcome(tr)} (length {tr['length']}, "
          f"contact mj_steps {(tr['ncon'] > 0).sum()}, max rows {tr['nefc'].max()})", file=sys.stderr)


def select(sim, make, want, max_candidates, label):
    """Draw candidates seed by seed, keep the first `want[kind]` of each outcome."""
    kept = {k: [] for k in want}
    counts = {k: 0 for k in want}
    for seed in range(max_candidates):
        policy, extra = make(seed)
        tr = sim.run(policy)
        kind = outcome(tr)
        counts[kind] += 1
        if len(kept[kind]) < want[kind]:
            tr["seed"] = seed
            tr.update(extra)
            kept[kind].append(tr)
            report(label, seed, tr)
        if all(len(kept[k]) >= want[k] for k in want):
            break
    print(f"{label}: {seed + 1} candidates, outcomes {counts}", file=sys.stderr)
    return kept


def closeness(tr):
    """How near the ball comes to the catch box: min over steps of the largest axis distance."""
    o = tr["obs"][: tr["length"] + 1, :3]
    return float(np.abs(o).max(axis=1).min())


def climb(sim, seed, kept, want, budget, label):
    """Random actions almost never reach the cup (none in 20000 draws): hill-climb one held-action
    sequence instead. Start from a uniform draw; each candidate redraws 1-4 of the 60 held actions
    uniformly in [-1, 1]^3 and is accepted when the ball gets at least as close to the catch box.
    Every sequence visited is still uniform actions held 5 steps; the search only selects. The
    first contact-without-catch and the first catch met along the way are kept if still wanted
    (at most one of each per climb)."""
    rng = np.random.Generator(np.random.PCG64(2_000_000 + seed))
    held = rng.uniform(-1.0, 1.0, (HORIZON // HOLD, ACT))

    def run(h):
        seq = np.repeat(h, HOLD, axis=0)
        return sim.run(lambda t, o: [float(x) for x in seq[t]])

    tr = run(held)
    best = closeness(tr)
    taken = set()  # at most one trajectory of each outcome per climb, for variety
    for it in range(budget):
        cand = held.copy()
        for b in rng.integers(0, len(held), rng.integers(1, 5)):
            cand[b] = rng.uniform(-1.0, 1.0, ACT)
        tr = run(cand)
        kind = outcome(tr)
        if kind != "free" and kind not in taken and len(kept[kind]) < want[kind]:
            tr["seed"] = 2_000_000 + seed
            kept[kind].append(tr)
            taken.add(kind)
            report(f"{label} (climb {seed}, candidate {it})", tr["seed"], tr)
        if kind == "caught":
            return
        c = closeness(tr)
        if c <= best:
            best, held = c, cand


def save(path, trs, with_params):
    arrays = {
        "obs": np.stack([t["obs"] for t in trs]),
        "actions": np.stack([t["actions"] for t in trs]),
        "lengths": np.array([t["length"] for t in trs], dtype=np.int64),
        "qpos": np.stack([t["qpos"] for t in trs]),
        "qvel": np.stack([t["qvel"] for t in trs]),
        "ncon": np.stack([t["ncon"] for t in trs]),
        "nefc": np.stack([t["nefc"] for t in trs]),
        "niter": np.stack([t["niter"] for t in trs]),
        "seeds": np.array([t["seed"] for t in trs], dtype=np.int64),
        "mujoco_version": np.array(mujoco.__version__),
    }
    if with_params:
        arrays["params"] = np.stack([t["params"] for t in trs])
    np.savez_compressed(path, **arrays)
    print(f"wrote {path} ({os.path.getsize(path)} bytes, {len(trs)} trajectories)", file=sys.stderr)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default=OUT, help="output directory (default tests/fixtures)")
    ap.add_argument("--per-outcome", type=int, nargs=3, default=[2, 2, 2],
                    metavar=("FREE", "CONTACT", "CAUGHT"),
                    help="trajectories kept per outcome, for each of the two sets")
    ap.add_argument("--max-candidates", type=int, default=20000)
    ap.add_argument("--climb-budget", type=int, default=3000)
    ap.add_argument("--seed", type=int, default=0,
                    help="base seed: every PCG64 seed below is offset by SEED * 10_000_000, so a "
                         "new seed records controllers and actions nobody chose (default 0: the "
                         "committed fixtures)")
    ap.add_argument("--only", choices=["policies", "actions", "multicontact"],
                    help="record one file only (the others are left as they are)")
    args = ap.parse_args()
    want = dict(zip(KINDS, args.per_outcome))
    base = args.seed * 10_000_000
    os.makedirs(args.out, exist_ok=True)
    sim = Sim()

    def policy_candidate(seed):
        rng = np.random.Generator(np.random.PCG64(base + seed))
        params = rng.uniform(-5.0, 5.0, NPARAMS)
        p = [float(x) for x in params]
        return (lambda t, o: act(p, o)), {"params": params}

    def actions_candidate(seed):
        rng = np.random.Generator(np.random.PCG64(base + 1_000_000 + seed))
        held = rng.uniform(-1.0, 1.0, (HORIZON // HOLD, ACT))
        seq = np.repeat(held, HOLD, axis=0)
        return (lambda t, o: [float(x) for x in seq[t]]), {"seed": base + 1_000_000 + seed}

    if args.only in (None, "multicontact"):
        multicontact(sim, os.path.join(args.out, "bic_multicontact.npz"), base)
    if args.only in (None, "policies"):
        kept = select(sim, policy_candidate, want, args.max_candidates, "policies")
        save(os.path.join(args.out, "bic_policies.npz"), flatten(kept, want, "policies"), True)
    if args.only not in (None, "actions"):
        return

    # Plain draws give the contact-free ones; the climb the others.
    free_only = {k: (want[k] if k == "free" else 0) for k in KINDS}
    kept = select(sim, actions_candidate, free_only, args.max_candidates, "actions")
    for k in KINDS:
        kept.setdefault(k, [])
    for seed in range(1000):
        if all(len(kept[k]) >= want[k] for k in KINDS):
            break
        climb(sim, base + seed, kept, want, args.climb_budget, "actions")
    save(os.path.join(args.out, "bic_actions.npz"), flatten(kept, want, "actions"), False)


def multicontact(sim, path, base, scenarios=2, steps=300):
    """Physics-level fixture for several simultaneous contacts, which random trajectories rarely
    reach: the ball dropped into the cup near the bottom's centre (where four capsules cross),
    with a random lateral offset and velocity, the cup driven by random controls held 10 mj_steps.
    Stored per scenario: the initial qpos/qvel (qacc_warmstart = 0), ctrl per mj_step and the
    MuJoCo state, ncon, nefc and Newton iterations after each mj_step."""
    m, d = sim.m, sim.d
    out = {k: [] for k in ["qpos0", "qvel0", "ctrl", "qpos", "qvel", "ncon", "nefc", "niter"]}
    for sc in range(scenarios):
        rng = np.random.Generator(np.random.PCG64(base + 3_000_000 + sc))
        rel = np.array([rng.uniform(-0.01, 0.01), rng.uniform(-0.01, 0.01),
                        -0.1 + 0.033 + rng.uniform(0.0, 0.01)])
        qpos0 = np.array([0.0, 0.0, 0.0, rel[0], rel[1], 0.6 + rel[2] - 0.2])
        qvel0 = np.concatenate([np.zeros(3), rng.uniform(-0.3, 0.3, 3)])
        ctrl = np.repeat(rng.uniform(-1.0, 1.0, (steps // 10, 3)), 10, axis=0)
        mujoco.mj_resetData(m, d)
        d.qpos[:], d.qvel[:] = qpos0, qvel0
        rec = {k: [] for k in ["qpos", "qvel", "ncon", "nefc", "niter"]}
        for j in range(steps):
            d.ctrl[:] = ctrl[j]
            mujoco.mj_step(m, d)
            rec["qpos"].append(d.qpos.copy())
            rec["qvel"].append(d.qvel.copy())
            rec["ncon"].append(d.ncon)
            rec["nefc"].append(d.nefc)
            rec["niter"].append(d.solver_niter[0])
        out["qpos0"].append(qpos0)
        out["qvel0"].append(qvel0)
        out["ctrl"].append(ctrl)
        for k in rec:
            out[k].append(np.array(rec[k]))
        print(f"multicontact: scenario {sc}: contacts per step up to {max(rec['ncon'])}, "
              f"{sum(1 for c in rec['ncon'] if c >= 3)} steps with >= 3", file=sys.stderr)
    arrays = {k: np.stack(v) for k, v in out.items()}
    for k in ["ncon", "nefc", "niter"]:
        arrays[k] = arrays[k].astype(np.int16)
    arrays["mujoco_version"] = np.array(mujoco.__version__)
    np.savez_compressed(path, **arrays)
    print(f"wrote {path} ({os.path.getsize(path)} bytes)", file=sys.stderr)


def flatten(kept, want, label):
    for k in KINDS:
        if len(kept.get(k, [])) < want[k]:
            print(f"{label}: WARNING only {len(kept.get(k, []))} '{k}' of {want[k]} wanted",
                  file=sys.stderr)
    return [tr for k in KINDS for tr in kept.get(k, [])[: want[k]]]


if __name__ == "__main__":
    main()
