"""Time per frame of the Python package's Estimator against the Rust API's on the same
frames, written into a section of docs/python.md.

    python python/bench_estimate.py [--set DREAM_DIR] [--reps 8] [--alternations 3] [--backend cpu]

Two comparisons, both on the same pixels (decoded by `robokeygen.read_image`, the CLI's
decoder) with the same frame ids:

- In one process, frame by frame: `Estimator.estimate` (timed in Python, numpy in and out
  included) against the Rust API's `Estimator::estimate` on the same frame (timed in Rust,
  `Estimator._rust_api_ms`), the order swapped every frame, so that both meet the same load
  (this machine runs other jobs). This is the figure the target is judged on.
- Across processes: `robokeygen bench estimate` (the binary) against the Python package,
  in alternating turns; a check that the extension's build is the binary's.

Without --set a clip is rendered first (`robokeygen synth`, xbox62, 640 x 480). Needs the
package installed (`pip install ./python`) and `cargo build --release`.
"""

import argparse
import json
import math
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
BEGIN, END = "<!-- bench_estimate.py: begin -->", "<!-- bench_estimate.py: end -->"


def frames_of(dataset: Path):
    """(image path, (fx, fy, cx, cy), id) of every frame, in the order `robokeygen` scans them:
    sequences by folder, frames by name (both in byte order), ids from 1."""
    out = []
    seqs = sorted({p.parent for p in dataset.rglob("[0-9]*.json")}, key=lambda p: str(p.relative_to(dataset)).encode())
    for seq in seqs:
        cam = json.loads((seq / "_camera_settings.json").read_text())["camera_settings"][0]["intrinsic_settings"]
        k = (cam["fx"], cam["fy"], cam["cx"], cam["cy"])
        for f in sorted(seq.glob("[0-9]*.json"), key=lambda p: p.name.encode()):
            out.append((seq / f"{f.name[:-5]}.rgb.jpg", k, len(out) + 1))
    return out


def rust_rounds(binary: Path, dataset: Path, rounds: int, backend: str):
    r = subprocess.run([str(binary), "bench", "estimate", str(dataset), "--rounds", str(rounds), "--backend", backend, "--json"], capture_output=True, text=True)
    if r.returncode != 0:
        sys.exit(f"robokeygen bench estimate failed:\n{r.stderr}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def python_rounds(est, frames, rounds: int):
    est.estimate(frames[0][0], frames[0][1], frame_id=frames[0][2])  # untimed, as the Rust side
    out = []
    for _ in range(rounds):
        t = time.perf_counter()
        for img, k, i in frames:
            est.estimate(img, k, frame_id=i)
        out.append((time.perf_counter() - t) * 1e3 / len(frames))
    return out


def interleaved(est, frames, reps: int):
    """(Rust ms, Python ms) per frame, the two calls back to back, which goes first swapped
    every frame; and each Python call's ms beyond the engine's own time."""
    img, k, i = frames[0]
    est.estimate(img, k, frame_id=i)
    est._rust_api_ms(img, k, frame_id=i)
    pairs, overhead = [], []
    for rep in range(reps):
        for j, (img, k, i) in enumerate(frames):

            def python():
                t = time.perf_counter()
                r = est.estimate(img, k, frame_id=i)
                wall = (time.perf_counter() - t) * 1e3
                # what the call adds around the engine's own pipeline time (its ms "total",
                # detector to refinement): the arrays in and out, the GIL, the line
                overhead.append(wall - dict(r.ms)["total"])
                return wall

            if (rep * len(frames) + j) % 2 == 0:
                r = est._rust_api_ms(img, k, frame_id=i)
                p = python()
            else:
                p = python()
                r = est._rust_api_ms(img, k, frame_id=i)
            pairs.append((r, p))
    return pairs, overhead


def quartiles(v):
    q = statistics.quantiles(v, n=4)
    return q[0], statistics.median(v), q[2]


def write_section(doc: Path, text: str):
    old = doc.read_text() if doc.exists() else ""
    block = f"{BEGIN}\n{text.rstrip()}\n{END}"
    if BEGIN in old and END in old:
        new = old[: old.index(BEGIN)] + block + old[old.index(END) + len(END) :]
    else:
        new = old.rstrip() + ("\n\n" if old else "") + block + "\n"
    tmp = doc.with_name(f".{doc.name}.{os.getpid()}.tmp")
    tmp.write_text(new)
    tmp.replace(doc)  # atomic: the doc is whole or as it was


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--set", type=Path, help="DREAM folder with images (default: render one)")
    ap.add_argument("--frames", type=int, default=6, help="frames to render without --set")
    ap.add_argument("--reps", type=int, default=8, help="passes over the frames, in one process")
    ap.add_argument("--rounds", type=int, default=2, help="timed passes per turn, across processes")
    ap.add_argument("--alternations", type=int, default=3, help="turns of Rust then Python, across processes")
    ap.add_argument("--backend", default="cpu", choices=["cpu", "gpu", "auto"])
    ap.add_argument("--bin", type=Path, default=REPO / "target" / "release" / "robokeygen")
    ap.add_argument("--doc", type=Path, default=REPO / "docs" / "python.md")
    ap.add_argument("--no-doc", action="store_true", help="print only")
    a = ap.parse_args()

    import numpy as np
    import robokeygen

    tmp = None
    dataset = a.set
    if dataset is None:
        tmp = tempfile.TemporaryDirectory(prefix="robokeygen-bench-")
        dataset = Path(tmp.name) / "set"
        subprocess.run([str(a.bin), "synth", "--camera", "xbox62", "--frames", str(a.frames), "--seq-len", str(a.frames), "--seed", "51", "--out", str(dataset)], check=True, capture_output=True)
    frames = [(robokeygen.read_image(p), k, i) for p, k, i in frames_of(dataset)]
    h, w, _ = frames[0][0].shape
    est = robokeygen.Estimator(backend=a.backend)
    load_before = os.getloadavg()
    pairs, overhead = interleaved(est, frames, a.reps)
    rust, py, paired = [], [], []
    for _ in range(a.alternations):
        r = rust_rounds(a.bin, dataset, a.rounds, a.backend)
        assert r["frames"] == len(frames), (r["frames"], len(frames))
        p = python_rounds(est, frames, a.rounds)
        rust += r["ms_per_frame"]
        py += p
        paired.append(statistics.mean(p) / statistics.mean(r["ms_per_frame"]))
    load_after = os.getloadavg()

    r_ms, p_ms = [r for r, _ in pairs], [p for _, p in pairs]
    ratios = [p / r for r, p in pairs]
    sum_ratio = sum(p_ms) / sum(r_ms)
    q = quartiles(ratios)
    # the per-pair ratio's geometric mean and its 95 % interval (normal on the log ratio)
    logs = [math.log(x) for x in ratios]
    half = 1.96 * statistics.stdev(logs) / math.sqrt(len(logs))
    geo = (math.exp(statistics.mean(logs) - half), math.exp(statistics.mean(logs)), math.exp(statistics.mean(logs) + half))
    fmt = lambda v: ", ".join(f"{x:.1f}" for x in v)
    q3 = lambda v, d=1: " / ".join(f"{x:.{d}f}" for x in quartiles(v))
    verdict = "met" if sum_ratio <= 1.05 else "not met"
    cmd = "python python/bench_estimate.py" + (f" --set {a.set}" if a.set else "") + f" --reps {a.reps} --alternations {a.alternations} --backend {a.backend}"
    text = f"""### Python against Rust, time per frame

`{cmd}`: {len(frames)} frames of {w} x {h}{'' if a.set else ' rendered by `robokeygen synth --camera xbox62`'}, {est.backend}; {os.cpu_count()} CPUs ({platform.machine()}), Python {platform.python_version()}, numpy {np.__version__}; load average {load_before[0]:.2f} before, {load_after[0]:.2f} after.

In one process, frame by frame ({len(pairs)} pairs, the order swapped every frame):

| ms per frame | quartiles (25 % / median / 75 %) | mean |
|---|---:|---:|
| Rust API, `Estimator::estimate` | {q3(r_ms)} | {statistics.mean(r_ms):.1f} |
| Python, `Estimator.estimate` | {q3(p_ms)} | {statistics.mean(p_ms):.1f} |

Python / Rust: **{sum_ratio:.3f}** over all pairs ({(sum_ratio - 1) * 100:+.1f} %; target: Python at most 5 % slower, {verdict}); per pair, quartiles {q[0]:.3f} / {q[1]:.3f} / {q[2]:.3f}, geometric mean {geo[1]:.3f} (95 % interval {geo[0]:.3f} to {geo[2]:.3f}). The pairs scatter with the machine's load; what the Python call adds is measured within each call instead: its time beyond the engine's own pipeline time (`Estimate.ms` total) is {q3(overhead, 2)} ms (quartiles), {100 * statistics.median(overhead) / statistics.median(p_ms):.2f} % of the median call.

Across processes (`robokeygen bench estimate` against the package, {a.alternations} turns of {a.rounds} rounds each, every round's mean ms per frame in the order run):

| | median ms per frame | rounds |
|---|---:|---|
| `robokeygen bench estimate` | {statistics.median(rust):.1f} | {fmt(rust)} |
| Python `Estimator.estimate` | {statistics.median(py):.1f} | {fmt(py)} |

Python / Rust per turn: {", ".join(f"{x:.3f}" for x in paired)} (rounds a few seconds apart meet different loads on a busy machine; the figure above is the one to judge by).
"""
    print(text)
    if not a.no_doc:
        write_section(a.doc, text)
        print(f"-> {a.doc}")


if __name__ == "__main__":
    main()
