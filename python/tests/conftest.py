"""Shared fixtures: a tiny rendered clip and the CLI's lines over it.

The clip is rendered by the repository's own binary (``robokeygen synth``), so the suite
needs ``cargo build --release`` first (``.ci/run`` runs it after the Rust tests) and a
Vulkan adapter for the renderer (lavapipe will do). ``ROBOKEYGEN_BIN`` names another binary.
"""

import json
import os
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
# 320 x 240: small enough to render and estimate quickly on a CPU
CAMERA = {"fx": 262.5, "fy": 262.5, "cx": 160.0, "cy": 120.0, "width": 320, "height": 240}


def binary() -> Path:
    b = Path(os.environ.get("ROBOKEYGEN_BIN", REPO / "target" / "release" / "robokeygen"))
    if not b.is_file():
        pytest.fail(f"{b}: not built; run `cargo build --release` in {REPO} first (or set ROBOKEYGEN_BIN)")
    return b


def run(*args) -> str:
    r = subprocess.run([str(binary()), *map(str, args)], capture_output=True, text=True)
    assert r.returncode == 0, f"robokeygen {' '.join(map(str, args))}:\n{r.stderr}"
    return r.stdout


def read_lines(path: Path) -> dict:
    """A CLI output file as {frame name: the line as written}."""
    out = {}
    for line in path.read_text().splitlines():
        out[json.loads(line)["frame"]] = line
    return out


class Clip:
    """One rendered sequence of frames and the CLI's answers for it."""

    def __init__(self, root: Path):
        self.root = root
        self.seq = root / "seq0000"
        self.frames = sorted(p.name[: -len(".json")] for p in self.seq.glob("[0-9]*.json"))
        cam = json.loads((self.seq / "_camera_settings.json").read_text())["camera_settings"][0]["intrinsic_settings"]
        self.k = (cam["fx"], cam["fy"], cam["cx"], cam["cy"])
        self.size = (cam["resolution"]["width"], cam["resolution"]["height"])

    def image(self, name: str) -> Path:
        return self.seq / f"{name}.rgb.jpg"

    def frame_json(self, name: str) -> dict:
        return json.loads((self.seq / f"{name}.json").read_text())


@pytest.fixture(scope="session")
def clip(tmp_path_factory) -> Clip:
    d = tmp_path_factory.mktemp("clip")
    cam = d / "small.json"
    cam.write_text(json.dumps(CAMERA))
    run("synth", "--camera", cam, "--frames", "3", "--seq-len", "3", "--seed", "41", "--renderers", "1", "--out", d / "set")
    c = Clip(d / "set")
    assert len(c.frames) == 3
    return c


@pytest.fixture(scope="session")
def cli_lines(clip, tmp_path_factory) -> dict:
    """{"single" | "online" | "lift": {frame name: line}} from the CLI over the clip (CPU)."""
    d = tmp_path_factory.mktemp("cli")
    out = {}
    for mode in ["single", "online"]:
        run("estimate", clip.root, "--mode", mode, "--backend", "cpu", "--out", d / f"{mode}.jsonl")
        out[mode] = read_lines(d / f"{mode}.jsonl")
    # The CLI's single-frame default, in its batches of 64: each frame's answer is its own,
    # so robokeygen.lift, one frame at a time, gives the same lines.
    run("lift", clip.root, "--backend", "cpu", "--out", d / "lift.jsonl")
    out["lift"] = read_lines(d / "lift.jsonl")
    return out


@pytest.fixture(scope="session")
def estimator():
    import robokeygen

    return robokeygen.Estimator(backend="cpu")
