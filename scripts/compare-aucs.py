#!/usr/bin/env python3
"""Every AUC of two `experiments targets` JSON reports (docs/results.json), row by row.

    scripts/compare-aucs.py OLD.json NEW.json [--limit 0.1]

Rows are matched on (camera, noisy, keypoints, method, k). Prints one line per row (old,
new, change) and the largest change; exits 1 when a row is missing from either report or
an AUC moves by more than --limit.
"""
import argparse
import json
import sys


def rows(path):
    with open(path) as f:
        doc = json.load(f)
    out = {}
    for r in doc["rows"]:
        key = (r["camera"], "noisy" if r["noisy"] else "exact", r["keypoints"], r["method"], r["k"])
        out[key] = r["summary"]["auc"]
    return out


def main():
    p = argparse.ArgumentParser()
    p.add_argument("old")
    p.add_argument("new")
    p.add_argument("--limit", type=float, default=0.1)
    a = p.parse_args()
    old, new = rows(a.old), rows(a.new)
    missing = sorted(set(old) ^ set(new))
    for key in missing:
        print(f"only in {'old' if key in old else 'new'}: {key}")
    worst = (0.0, None)
    for key in sorted(set(old) & set(new)):
        d = new[key] - old[key]
        print(f"{' | '.join(map(str, key))}: {old[key]:.3f} -> {new[key]:.3f} ({d:+.3f})")
        if abs(d) > abs(worst[0]):
            worst = (d, key)
    moved = sum(abs(new[k] - old[k]) > a.limit for k in set(old) & set(new))
    print(f"{len(set(old) & set(new))} rows compared; largest change {worst[0]:+.3f} at {worst[1]}; "
          f"{moved} rows moved by more than {a.limit}")
    sys.exit(1 if missing or moved else 0)


if __name__ == "__main__":
    main()
