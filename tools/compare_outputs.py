#!/usr/bin/env python3
"""Compares the outputs of two `mbns run` folders or two `mbns sweep` + `mbns report` folders.

    python3 tools/compare_outputs.py REF NEW

Run folders: every field of REF's summary.json, every array of its archive.npz, data.npz and
model_archive.npz, and every metrics.jsonl field but the wall-clock ones must be equal (bit for
bit; NaN equals NaN; same dtype and JSON type) in NEW. Sweep folders: every column of REF's results.csv must hold the same
values in NEW (columns NEW adds are ignored; wall-clock columns are skipped). New fields, arrays
and columns are allowed. Exits 1 on the first difference list.
"""
import csv
import json
import math
import sys
from pathlib import Path

import numpy as np


def same(a, b):
    # A field that changed type (1 → 1.0, true → 1) is a difference too.
    if type(a) is not type(b):
        return False
    if isinstance(a, float) and isinstance(b, float):
        return a == b or (math.isnan(a) and math.isnan(b))
    if isinstance(a, dict) and isinstance(b, dict):
        return all(k in b and same(v, b[k]) for k, v in a.items())
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
    return a == b


def timeless(m):
    return {k: v for k, v in m.items() if not k.endswith("_seconds")}


def compare_run(ref, new, bad):
    s_ref = json.loads((ref / "summary.json").read_text())
    s_new = json.loads((new / "summary.json").read_text())
    for k, v in s_ref.items():
        if k not in s_new or not same(v, s_new[k]):
            bad.append(f"summary.json {k}: {v!r} vs {s_new.get(k)!r}")
    for name in ["archive.npz", "data.npz", "model_archive.npz"]:
        if not (ref / name).exists():
            continue
        a, b = np.load(ref / name), np.load(new / name)
        for k in a.files:
            if k not in b.files:
                bad.append(f"{name}: array {k} missing")
            elif a[k].dtype != b[k].dtype:
                bad.append(f"{name}: array {k} is {b[k].dtype}, was {a[k].dtype}")
            elif a[k].shape != b[k].shape or not np.array_equal(a[k], b[k], equal_nan=a[k].dtype.kind == "f"):
                bad.append(f"{name}: array {k} differs")
    m_ref = [json.loads(l) for l in (ref / "metrics.jsonl").read_text().splitlines() if l.strip()]
    m_new = [json.loads(l) for l in (new / "metrics.jsonl").read_text().splitlines() if l.strip()]
    if len(m_ref) != len(m_new):
        bad.append(f"metrics.jsonl: {len(m_ref)} vs {len(m_new)} lines")
    for i, (x, y) in enumerate(zip(m_ref, m_new)):
        for k, v in timeless(x).items():
            if k not in y or not same(v, y[k]):
                bad.append(f"metrics.jsonl line {i} {k}: {v!r} vs {y.get(k)!r}")


def compare_sweep(ref, new, bad):
    def rows(p):
        with open(p / "results.csv", newline="") as f:
            return list(csv.DictReader(f))
    r_ref, r_new = rows(ref), rows(new)
    if len(r_ref) != len(r_new):
        bad.append(f"results.csv: {len(r_ref)} vs {len(r_new)} rows")
    for i, (x, y) in enumerate(zip(r_ref, r_new)):
        for k, v in x.items():
            if k.endswith("seconds"):
                continue
            if k not in y:
                bad.append(f"results.csv: column {k} missing")
                return
            if v != y[k]:
                bad.append(f"results.csv row {i} ({x.get('id', '')}) {k}: {v} vs {y[k]}")


def main():
    ref, new = Path(sys.argv[1]), Path(sys.argv[2])
    bad = []
    if (ref / "results.csv").exists():
        compare_sweep(ref, new, bad)
        what = "results.csv"
    else:
        compare_run(ref, new, bad)
        what = "summary.json, archive/data/model_archive.npz, metrics.jsonl"
    if bad:
        print("\n".join(bad[:50]))
        print(f"{len(bad)} differences")
        sys.exit(1)
    print(f"equal: {what} of {ref} and {new}")


if __name__ == "__main__":
    main()
