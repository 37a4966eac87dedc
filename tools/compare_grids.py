#!/usr/bin/env python3
"""Compares two reports of the same sweep grid run with different settings (e.g. bf16 against f32).

    python3 tools/compare_grids.py REF_results.csv NEW_results.csv [--md OUT.md]

For every env × init × budget × horizon: the mean over repetitions of the cells' mean errors (what
`report.md` shows) in REF and NEW, the spread of those cell means over repetitions (std, ddof=1),
and z = (NEW - REF) / sqrt(s_ref^2/n + s_new^2/n): how many standard errors of the difference
the change is (|z| < 2: within the repetition noise), and the paired z over repetitions (both
grids share seeds, data and test set, so repetition r of one is repetition r of the other with
only the setting changed): mean(NEW_r - REF_r) / (std / sqrt(n)), and the relative change.
"""
import csv
import math
import sys
from collections import defaultdict


def load(path):
    cells = defaultdict(list)
    for r in csv.DictReader(open(path)):
        key = (r["env"], r["init"], int(r["episodes"]), r["horizon"])
        cells[key].append((int(r["repetition"]), float(r["mean"]), float(r["median"])))
    return cells


def stats(xs):
    n = len(xs)
    m = sum(xs) / n
    s = math.sqrt(sum((x - m) ** 2 for x in xs) / (n - 1)) if n > 1 else float("nan")
    return m, s, n


def main():
    args = sys.argv[1:]
    md = None
    if "--md" in args:
        i = args.index("--md")
        md = args[i + 1]
        del args[i : i + 2]
    ref, new = load(args[0]), load(args[1])
    order = {"1": 0, "20": 1, "full": 2}
    keys = sorted(set(ref) & set(new), key=lambda k: (k[0], k[1], k[2], order.get(k[3], 9)))
    lines = [
        "| env | init | budget | horizon | REF mean (rep. std) | NEW mean (rep. std) | z | paired z | relative |",
        "|---|---|---:|---:|---|---|---:|---:|---:|",
    ]
    zs = defaultdict(list)
    pzs = defaultdict(list)
    for k in keys:
        a = stats([m for _, m, _ in sorted(ref[k])])
        b = stats([m for _, m, _ in sorted(new[k])])
        se = math.sqrt(a[1] ** 2 / a[2] + b[1] ** 2 / b[2])
        z = (b[0] - a[0]) / se if se > 0 else 0.0
        zs[k[3]].append(z)
        ra, rb = dict((r, m) for r, m, _ in ref[k]), dict((r, m) for r, m, _ in new[k])
        d = [rb[r] - ra[r] for r in sorted(ra) if r in rb]
        pd = stats(d) if len(d) > 1 else (float("nan"), float("nan"), len(d))
        pz = pd[0] / (pd[1] / math.sqrt(pd[2])) if pd[1] > 0 else 0.0
        pzs[k[3]].append(pz)
        lines.append(
            f"| {k[0]} | {k[1]} | {k[2]} | {k[3]} | {a[0]:.4f} ({a[1]:.4f}) | {b[0]:.4f} ({b[1]:.4f}) "
            f"| {z:+.2f} | {pz:+.2f} | {(b[0] - a[0]) / a[0]:+.4f} |"
        )
    summary = []
    for h in sorted(zs, key=lambda h: order.get(h, 9)):
        v = zs[h]
        big = sum(1 for z in v if abs(z) > 2)
        summary.append(
            f"horizon {h}: {len(v)} groups, |z| median {sorted(map(abs, v))[len(v) // 2]:.2f}, "
            f"max {max(map(abs, v)):.2f}, |z| > 2 in {big}, NEW higher in {sum(1 for z in v if z > 0)}; "
            f"paired |z| median {sorted(map(abs, pzs[h]))[len(v) // 2]:.2f}, max {max(map(abs, pzs[h])):.2f}, "
            f"> 2 in {sum(1 for z in pzs[h] if abs(z) > 2)}"
        )
    out = "\n".join(summary) + "\n\n" + "\n".join(lines) + "\n"
    print(out)
    if md:
        open(md, "w").write(out)


if __name__ == "__main__":
    main()
