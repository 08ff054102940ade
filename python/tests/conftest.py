"""Shared fixtures of the gcls Python tests: the CLI, small scenes, a tiny PNG reader."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

import gcls

ROOT = Path(__file__).resolve().parents[2]

#: A 160 x 120 crop of the paper's camera (its focal length: 0.165 mm per px at Z = 0, about
#: 1.2 projector px) at the centre of the field: 26 frames of 19 Kpix that decode as the
#: full-size camera's do.
SMALL_RIG = """
seed = 3
supersampling = 1
[rig]
preset = "paper"
[rig.camera]
width = 160
height = 120
focal_px = [2970.85, 2970.85]
"""

GAUGE_SCENE = SMALL_RIG + """
[[mesh]]
part = "plane"
size_mm = [400.0, 300.0]
albedo = 0.5
[[mesh]]
part = "gauge"
albedo = 0.8
"""


def plane_scene(height_mm: float, extra: str = "") -> str:
    """The small rig over a plane at ``height_mm``."""
    return SMALL_RIG + extra + f"""
[[mesh]]
part = "plane"
size_mm = [400.0, 300.0]
translate_mm = [0.0, 0.0, {height_mm}]
albedo = 0.7
"""


def gpu_available() -> bool:
    try:
        return not gcls.device_name("gpu").startswith("cpu")
    except RuntimeError:
        if os.environ.get("GCLS_REQUIRE_GPU") == "1":
            raise
        return False


def devices():
    """The devices to compare on: the CPU twins always, the GPU where there is an adapter (and
    always under GCLS_REQUIRE_GPU=1, where a missing adapter fails the test)."""
    out = ["cpu"]
    if os.environ.get("GCLS_REQUIRE_GPU") == "1" or gpu_available():
        out.append("gpu")
    return out


@pytest.fixture(scope="session")
def gcls_bin() -> Path:
    """The CLI (GCLS_BIN, else target/release/gcls)."""
    p = Path(os.environ.get("GCLS_BIN", ROOT / "target" / "release" / "gcls"))
    if not p.is_file():
        pytest.fail(f"the gcls CLI is not built at {p} (cargo build --release, or set GCLS_BIN)")
    return p


def run_cli(gcls_bin: Path, *args: str, device: str = "cpu") -> subprocess.CompletedProcess:
    r = subprocess.run([str(gcls_bin), "--device", device, *map(str, args)], capture_output=True, text=True)
    if r.returncode != 0:
        raise AssertionError(f"gcls {' '.join(map(str, args))} failed:\n{r.stderr}")
    return r


@pytest.fixture(scope="session")
def gauge_toml(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("scene") / "gauge.toml"
    p.write_text(GAUGE_SCENE)
    return p


@pytest.fixture(scope="session")
def gauge_stack(tmp_path_factory, gcls_bin, gauge_toml) -> Path:
    """The gauge scene synthesized by the CLI (CPU twins)."""
    out = tmp_path_factory.mktemp("cli") / "gauge"
    run_cli(gcls_bin, "synth", gauge_toml, "-o", out)
    return out


def read_png(path: Path) -> np.ndarray:
    """A grayscale PNG (8 or 16 bits, what gcls writes) as a H x W array, read with Pillow."""
    from PIL import Image

    with Image.open(path) as im:
        return np.asarray(im)


def bits(a: np.ndarray) -> np.ndarray:
    """The bit patterns of a float32 array (NaN payloads included): bit-for-bit comparison."""
    return np.ascontiguousarray(a, dtype=np.float32).view(np.uint32)
