"""gcls.batch on a local Ray (2 CPUs): dataset synthesis, reruns, a killed worker, decode_many,
and the gcls-dataset command."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

import gcls
from gcls import batch
from conftest import bits

ray = pytest.importorskip("ray")

SPEC = {
    "seed": 11,
    "count": 3,
    "device": "cpu",
    "scene": {
        "supersampling": 1,
        "rig": {"preset": "paper", "camera": {"width": 96, "height": 72, "focal_px": [222.8, 222.8]}},
        "mesh": [{"part": "plane", "size_mm": [400.0, 300.0], "albedo": 0.5}],
    },
    "draw": {
        "parts": ["gauge", "stepped", "sphere"],
        "translate_mm": [[-10, 10], [-10, 10], [0, 5]],
        "rotate_deg": [[0, 0], [0, 0], [-20, 20]],
        "albedo": [0.5, 0.9],
        "read_noise_e": [4, 12],
        "patterns": [{"axes": ["columns"], "period_px": 8}, {"axes": ["columns", "rows"], "period_px": 16}],
    },
}


@pytest.fixture(scope="module")
def local_ray():
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, ignore_reinit_error=True)
    yield ray
    ray.shutdown()


def _check_scan(d: Path, index: int):
    """A scan directory is complete: its record, manifest, every frame and the truth."""
    rec = json.loads((d / batch.SCAN_RECORD).read_text())
    assert rec["index"] == index
    manifest = json.loads((d / "stack.json").read_text())
    assert len(manifest["frames"]) == rec["frames"]
    for e in manifest["frames"]:
        assert (d / e["file"]).stat().st_size > 0
    for name in ("xyz.npy", "projector_u.npy", "mask.png", "truth.json"):
        assert (d / "truth" / name).is_file()


def _scans(out: Path):
    return sorted(p for p in out.iterdir() if p.name.startswith("scan_"))


def test_dataset_rerun_and_decode_many(local_ray, tmp_path):
    out = tmp_path / "ds"
    r = batch.synth_dataset(SPEC, None, out, progress=False)
    assert r.made == 3 and [x["index"] for x in r.results] == [0, 1, 2]
    assert [p.name for p in _scans(out)] == ["scan_000000", "scan_000001", "scan_000002"]
    for i, d in enumerate(_scans(out)):
        _check_scan(d, i)
    # The same index gives the same scan, here or in a plain loop.
    serial = batch.synth_dataset(SPEC, 1, tmp_path / "serial", serial=True, progress=False)
    assert serial.made == 1
    a = np.load(out / "scan_000000" / "truth" / "xyz.npy")
    b = np.load(tmp_path / "serial" / "scan_000000" / "truth" / "xyz.npy")
    np.testing.assert_array_equal(bits(a), bits(b))
    # A rerun skips what is done and makes what is missing.
    again = batch.synth_dataset(SPEC, 4, out, progress=False)
    assert again.made == 1 and sum(x["skipped"] for x in again.results) == 3
    dec = batch.decode_many(_scans(out), device="cpu", progress=False)
    assert dec.made == 4
    for x, d in zip(dec.results, _scans(out)):
        direct = gcls.decode_stack(d, device="cpu")
        np.testing.assert_array_equal(bits(np.load(Path(x["path"]) / "columns_coord.npy")), bits(direct["columns"].coord_px))
    assert batch.decode_many(_scans(out), device="cpu", progress=False).made == 0


def test_killed_worker_batch_completes(local_ray, tmp_path):
    """A worker process is killed while it synthesizes a scan; Ray retries the task and the
    dataset ends complete: every scan once, none half-written, none left staged."""
    out = tmp_path / "ds"
    n = 8
    killed = []

    def killer():
        deadline = time.time() + 120
        while time.time() < deadline and not killed:
            for note in out.glob(".scan_*.pid"):
                # A scan being synthesized: its task runs now, in the worker the note names.
                try:
                    pid = int(note.read_text())
                except (OSError, ValueError):
                    continue
                if pid != os.getpid():
                    try:
                        os.kill(pid, signal.SIGKILL)
                    except ProcessLookupError:
                        continue
                    killed.append((note.name, pid))
                    return
            time.sleep(0.005)

    spec = dict(SPEC, scene=dict(SPEC["scene"], supersampling=2))
    out.mkdir()
    t = threading.Thread(target=killer)
    t.start()
    r = batch.synth_dataset(spec, n, out, progress=False, retries=3)
    t.join()
    assert killed, "no worker was caught mid-scan"
    scans = _scans(out)
    assert [p.name for p in scans] == [batch.scan_name(i) for i in range(n)]
    for i, d in enumerate(scans):
        _check_scan(d, i)
    assert len(r.results) == n
    assert not [p for p in out.iterdir() if p.name.startswith(".")], list(out.iterdir())


def test_dataset_command(tmp_path):
    spec = tmp_path / "spec.toml"
    spec.write_text(
        """seed = 2
count = 2
device = "cpu"
[scene]
supersampling = 1
[scene.rig]
preset = "paper"
[scene.rig.camera]
width = 64
height = 48
focal_px = [148.5, 148.5]
[draw]
parts = ["gauge"]
albedo = [0.5, 0.9]
"""
    )
    out = tmp_path / "ds"
    r = subprocess.run([sys.executable, "-m", "gcls", "dataset", str(spec), "-o", str(out), "--serial", "--quiet"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "2 made" in r.stdout
    assert [p.name for p in _scans(out)] == ["scan_000000", "scan_000001"]
    r = subprocess.run([sys.executable, "-m", "gcls", "dataset", str(spec), "-o", str(out), "--serial", "--quiet"], capture_output=True, text=True)
    assert r.returncode == 0 and "0 made, 2 skipped" in r.stdout, r.stdout + r.stderr
    # The console script is installed beside the interpreter.
    script = Path(sys.executable).parent / "gcls-dataset"
    r = subprocess.run([str(script), "--help"], capture_output=True, text=True)
    assert r.returncode == 0 and "--ray ADDRESS" in r.stdout
    bad = subprocess.run([sys.executable, "-m", "gcls", "dataset", str(tmp_path / "none.toml"), "-o", str(out), "--serial"], capture_output=True, text=True)
    assert bad.returncode == 1 and "none.toml" in bad.stderr
