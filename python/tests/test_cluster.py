"""gcls-dataset against a Ray cluster started apart from the driver (`ray start --head`), as a
user would run it on a workstation or a cluster: `--ray ADDRESS` connects to it, the scans run
on its workers, and the driver leaves the cluster running."""

import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

ray = pytest.importorskip("ray")

SPEC = """seed = 3
count = 3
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


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def head_node():
    """A one-node Ray cluster in its own process group and temp dir (short: Ray's sockets live
    there), stopped by signalling that group only, so that other Ray instances on the machine
    are left alone."""
    ray_bin = Path(sys.executable).parent / "ray"
    if not ray_bin.exists():
        pytest.fail(f"no ray command beside {sys.executable}")
    port = _free_port()
    temp = tempfile.mkdtemp(prefix="gcr", dir="/tmp")
    env = dict(os.environ, RAY_USAGE_STATS_ENABLED="0")
    env.pop("RAY_ADDRESS", None)
    head = subprocess.Popen(
        [str(ray_bin), "start", "--head", "--block", f"--port={port}", "--num-cpus=2",
         "--include-dashboard=false", f"--temp-dir={temp}", "--disable-usage-stats"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env, start_new_session=True,
    )
    address = f"127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 120
        while True:
            if head.poll() is not None:
                pytest.fail(f"ray start exited {head.returncode}: {head.stdout.read()}")
            try:
                with socket.create_connection(("127.0.0.1", port), timeout=1):
                    break
            except OSError:
                if time.monotonic() > deadline:
                    pytest.fail("the Ray head did not listen within 120 s")
                time.sleep(0.5)
        yield address
    finally:
        os.killpg(head.pid, signal.SIGTERM)
        try:
            head.wait(timeout=60)
        except subprocess.TimeoutExpired:
            os.killpg(head.pid, signal.SIGKILL)
            head.wait()
        shutil.rmtree(temp, ignore_errors=True)


def _scans(out: Path):
    return sorted(p for p in out.iterdir() if p.name.startswith("scan_"))


def test_dataset_command_on_a_running_cluster(head_node, tmp_path):
    spec = tmp_path / "spec.toml"
    spec.write_text(SPEC)
    out = tmp_path / "ds"
    env = dict(os.environ, RAY_USAGE_STATS_ENABLED="0")
    env.pop("RAY_ADDRESS", None)
    cmd = [sys.executable, "-m", "gcls", "dataset", str(spec), "-o", str(out), "--ray", head_node, "--quiet"]
    r = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "3 made" in r.stdout, r.stdout
    assert [p.name for p in _scans(out)] == ["scan_000000", "scan_000001", "scan_000002"]
    for d in _scans(out):
        assert (d / "stack.json").is_file() and (d / "truth").is_dir(), sorted(os.listdir(d))
    # The cluster outlives the driver: a second run connects again and skips what exists.
    r = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=600)
    assert r.returncode == 0 and "0 made, 3 skipped" in r.stdout, r.stdout + r.stderr


def test_dataset_command_names_an_unreachable_cluster(tmp_path):
    spec = tmp_path / "spec.toml"
    spec.write_text(SPEC)
    env = dict(os.environ, RAY_USAGE_STATS_ENABLED="0")
    env.pop("RAY_ADDRESS", None)
    port = _free_port()
    r = subprocess.run(
        [sys.executable, "-m", "gcls", "dataset", str(spec), "-o", str(tmp_path / "ds"), "--ray", f"127.0.0.1:{port}", "--quiet"],
        capture_output=True, text=True, env=env, timeout=300,
    )
    assert r.returncode != 0
    assert f"127.0.0.1:{port}" in r.stderr, r.stderr
    assert not (tmp_path / "ds").exists() or not _scans(tmp_path / "ds")
