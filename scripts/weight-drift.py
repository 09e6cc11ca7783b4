#!/usr/bin/env python3
"""How far a trained network's weights moved from where they started, layer by layer.

    scripts/weight-drift.py START.safetensors TRAINED.safetensors [--markdown]

For every weight tensor NAME.w present in both files (F16 or F32): its size and the
relative change ||trained - start|| / ||start||, in the start file's order; a summary line
gives the median over the layers. Used on MoveNet Thunder's features against the shipped
detector (run 10) to see how much of the real-photograph features survived training on
renders (docs/design-detect.md, "Frozen features"). Pure Python: no numpy on the machines
this runs on.
"""
import json
import math
import struct
import sys


def load(path):
    with open(path, "rb") as f:
        raw = f.read()
    (n,) = struct.unpack("<Q", raw[:8])
    header = json.loads(raw[8 : 8 + n])
    tensors = {}
    for name, meta in header.items():
        if name == "__metadata__":
            continue
        start, end = meta["data_offsets"]
        fmt = {"F16": "e", "F32": "f"}.get(meta["dtype"])
        if fmt is None:
            sys.exit(f"{path}: tensor {name} has dtype {meta['dtype']}; expected F16 or F32")
        count = (end - start) // struct.calcsize(fmt)
        tensors[name] = (start, struct.unpack(f"<{count}{fmt}", raw[8 + n + start : 8 + n + end]))
    return tensors


def main(argv):
    args = [a for a in argv if not a.startswith("--")]
    if len(args) != 2:
        sys.exit(__doc__.strip())
    start, trained = load(args[0]), load(args[1])
    rows = []
    for name, (offset, a) in sorted(start.items(), key=lambda kv: kv[1][0]):
        if not name.endswith(".w") or name not in trained:
            continue
        b = trained[name][1]
        if len(a) != len(b):
            sys.exit(f"{args[1]}: tensor {name} has {len(b)} values; {args[0]} has {len(a)}")
        na = math.sqrt(sum(v * v for v in a))
        nd = math.sqrt(sum((p - q) ** 2 for p, q in zip(a, b)))
        rows.append((name, len(a), nd / na if na > 0 else float("nan")))
    if not rows:
        sys.exit(f"{args[0]} and {args[1]} share no NAME.w tensor")
    md = "--markdown" in argv
    if md:
        print("| tensor | values | relative change |\n|---|---|---|")
    for name, size, rel in rows:
        print(f"| {name} | {size} | {rel:.3f} |" if md else f"{name:24s} {size:9d} {rel:7.3f}")
    rels = sorted(r for _, _, r in rows)
    big = sum(1 for r in rels if r > 0.25)
    print(f"\n{len(rows)} tensors: median relative change {rels[len(rels) // 2]:.3f}, {big} above 0.25, largest {rels[-1]:.3f}")


if __name__ == "__main__":
    main(sys.argv[1:])
