"""Markdown tables of examples/efficiency.rs runs (runs.jsonl): ratio per seed per setting.

The ratio itself is computed by the harness (mbns::eval::coverage); this only formats it.
usage: python3 tools/efficiency_table.py experiments/results/efficiency/runs.jsonl
"""
import json, sys, statistics
from collections import defaultdict

rows = defaultdict(dict)
for line in open(sys.argv[1]):
    v = json.loads(line)
    rows[(v["env"], v["tag"])][v["seed"]] = v
print("| env | setting | seeds | coverage (10×10 or 5³) per seed | ratio per seed | median ratio | s/run |")
print("|---|---|---|---|---|---|---|")
for (env, tag), by in sorted(rows.items()):
    seeds = sorted(by)
    cov = " ".join(f"{by[s]['coverage']:.2f}" for s in seeds)
    rat = " ".join(("> " if by[s]["lower_bound"] else "") + f"{by[s]['ratio']:.2f}" for s in seeds)
    med = statistics.median(by[s]["ratio"] for s in seeds)
    sec = statistics.median(by[s]["seconds"] for s in seeds)
    print(f"| {env} | `{tag}` | {','.join(map(str, seeds))} | {cov} | {rat} | {med:.2f} | {sec:.0f} |")
