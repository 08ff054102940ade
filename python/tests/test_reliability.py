"""The Python API reads and writes through the library's guarded paths, as the CLI does: no
output over or inside an input, no file gcls did not write replaced, only regular files read,
samples checked against the bit depth, the memory limit honoured, Ctrl-C leaving nothing."""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import textwrap
import threading
from pathlib import Path

import numpy as np
import pytest

import gcls
from conftest import SMALL_RIG, bits, plane_scene


def snapshot(root: Path) -> dict:
    """Every entry under ``root`` (not following symlinks): kind and content hash."""
    out = {}
    for p in sorted(Path(root).rglob("*")):
        rel = str(p.relative_to(root))
        if p.is_symlink():
            out[rel] = ("link", os.readlink(p))
        elif p.is_fifo():
            out[rel] = "fifo"
        elif p.is_dir():
            out[rel] = "dir"
        elif p.is_file():
            out[rel] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


@pytest.fixture(scope="module")
def stack(tmp_path_factory) -> Path:
    """A small synthesized stack directory (160 x 120 px, 26 frames), written by gcls."""
    s = tmp_path_factory.mktemp("rel") / "S"
    gcls.synth(plane_scene(0.0), device="cpu", out=s)
    return s


@pytest.fixture(scope="module")
def small() -> gcls.Synth:
    return gcls.synth(plane_scene(0.0), device="cpu")


@pytest.fixture(scope="module")
def cal(small) -> gcls.Calibration:
    """A calibration of the stack's camera, fitted from made-up code maps (only its size and
    axis matter here)."""
    h, w = small.frames.shape[1:]
    xs = np.tile(np.arange(w, dtype=np.float32), (h, 1))
    codes = [xs + np.float32(0.25 * k) for k in range(3)]
    return gcls.calibrate_planes(codes, [0.0, 5.0, 10.0], axis="columns", device="cpu")


@pytest.fixture(scope="module")
def cal_file(cal, tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("cal") / "c.gcal"
    cal.write(p)
    return p


# ---------------------------------------------------------------------------------------------
# Data loss: outputs over or inside inputs, files gcls did not write.


def _outputs_over(stack: Path, tmp_path: Path) -> dict:
    link = tmp_path / "link"
    link.symlink_to(stack)
    return {
        "same": stack,
        "sub": stack / "sub",
        "truth": stack / "truth",
        "manifest": stack / "stack.json",
        "symlink": link,
        "symlink_sub": link / "sub",
    }


@pytest.mark.parametrize("kind", ["same", "sub", "truth", "manifest", "symlink", "symlink_sub"])
def test_decode_stack_never_writes_over_or_inside_its_input(stack, tmp_path, kind):
    out = _outputs_over(stack, tmp_path)[kind]
    before, around = snapshot(stack.parent), snapshot(tmp_path)
    with pytest.raises(ValueError, match="input .* of this command; gcls never writes over its inputs"):
        gcls.decode_stack(stack, device="cpu", out=out)
    assert snapshot(stack.parent) == before
    assert snapshot(tmp_path) == around


@pytest.mark.parametrize("kind", ["same", "sub", "symlink", "calibration"])
def test_measure_stack_never_writes_over_its_inputs(stack, cal_file, tmp_path, kind):
    outs = _outputs_over(stack, tmp_path)
    outs["calibration"] = cal_file
    before, cal_before = snapshot(stack.parent), snapshot(cal_file.parent)
    with pytest.raises(ValueError, match="input"):
        gcls.measure_stack(stack, cal_file, outs[kind], device="cpu")
    assert snapshot(stack.parent) == before
    assert snapshot(cal_file.parent) == cal_before


def test_synth_output_over_its_scene_file_refused(tmp_path):
    scene = tmp_path / "scene.toml"
    scene.write_text(plane_scene(0.0))
    before = snapshot(tmp_path)
    with pytest.raises(ValueError, match="is the input"):
        gcls.synth(scene, device="cpu", out=scene)
    assert snapshot(tmp_path) == before


def test_inputs_bind_only_their_call(stack, tmp_path):
    """A stack read by one call may be written by a later one (a new synth over an earlier
    synth's output), as two CLI commands may."""
    out = tmp_path / "S2"
    gcls.synth(plane_scene(0.0), device="cpu", out=out)
    gcls.decode_stack(out, device="cpu")
    gcls.synth(plane_scene(1.0), device="cpu", out=out)
    assert (out / "stack.json").is_file()


def test_calibration_write_replaces_only_a_gcal(cal, stack, tmp_path):
    manifest_before = snapshot(stack.parent)
    with pytest.raises(ValueError, match="gcls does not overwrite files it did not write"):
        cal.write(stack / "stack.json")
    foreign = tmp_path / "notes.gcal"
    foreign.write_text("my notes")
    with pytest.raises(ValueError, match="notes.gcal exists and is not a file of this kind gcls wrote"):
        cal.write(foreign)
    link = tmp_path / "link.gcal"
    link.symlink_to(foreign)
    with pytest.raises(ValueError, match="link.gcal exists and is not"):
        cal.write(link)
    with pytest.raises(ValueError, match="is a directory, expected a file"):
        cal.write(tmp_path)
    fifo = tmp_path / "fifo.gcal"
    os.mkfifo(fifo)
    with pytest.raises(ValueError, match="fifo.gcal is a FIFO \\(named pipe\\), not a regular file"):
        cal.write(fifo)
    assert foreign.read_text() == "my notes"
    assert snapshot(stack.parent) == manifest_before
    # A new file, then the same file again (a .gcal gcls wrote): written whole, read back.
    p = tmp_path / "new.gcal"
    cal.write(p)
    cal.write(p)
    back = gcls.Calibration.read(p)
    np.testing.assert_array_equal(bits(back.d_px), bits(cal.d_px))
    assert not [q.name for q in tmp_path.iterdir() if q.name.endswith(".partial")]


# ---------------------------------------------------------------------------------------------
# Silent wrong results: samples beyond the bit depth.


def test_uint16_samples_beyond_bit_depth_refused(small, cal):
    frames = small.frames.astype(np.uint16) * np.uint16(114)  # up to 29,070
    with pytest.raises(ValueError, match=r"frames\[\d+\]: sample value \d+ at pixel \(\d+, \d+\) exceeds 4095, the largest value of camera.bit_depth 12"):
        gcls.decode(frames, small.manifest, device="cpu", bit_depth=12)
    # One sample over: named by frame and pixel; the same frames within 12 bits decode.
    ok = small.frames.astype(np.uint16) * np.uint16(16)  # up to 4,080
    bad = ok.copy()
    bad[5, 2, 3] = 4096
    with pytest.raises(ValueError, match=r"frames\[5\]: sample value 4096 at pixel \(3, 2\) exceeds 4095"):
        gcls.decode(bad, small.manifest, device="cpu", bit_depth=12)
    with pytest.raises(ValueError, match=r"frames\[5\]: sample value 4096 at pixel \(3, 2\)"):
        gcls.measure(bad, small.manifest, cal, device="cpu", bit_depth=12)
    assert gcls.decode(ok, small.manifest, device="cpu", bit_depth=12).valid.mean() > 0.5
    assert gcls.decode(bad, small.manifest, device="cpu", bit_depth=16).valid.mean() > 0.5


# ---------------------------------------------------------------------------------------------
# Readers: every path through the CLI's checks (a child process, so that a reader that blocks
# or reads without end fails the test instead of hanging it).

CHILD = textwrap.dedent(
    """
    import json, os, sys
    from pathlib import Path
    import numpy as np
    import gcls, gcls.batch
    root, stack, cal = Path(sys.argv[1]), Path(sys.argv[2]), Path(sys.argv[3])
    small = json.loads((stack / "stack.json").read_text())
    h, w = small["camera"]["height"], small["camera"]["width"]
    frames = np.zeros((len(small["frames"]), h, w), np.uint8)
    apis = {
        "decode_manifest": (".json", lambda p: gcls.decode(frames, p, device="cpu")),
        "decode_stack": (".json", lambda p: gcls.decode_stack(p, device="cpu")),
        "synth_scene": (".toml", lambda p: gcls.synth(Path(p), device="cpu")),
        "calibration_read": (".gcal", lambda p: gcls.Calibration.read(p)),
        "measure_calibration": (".gcal", lambda p: gcls.measure_stack(stack, p, root / "m_out", device="cpu")),
        "measure_stack": (".json", lambda p: gcls.measure_stack(p, cal, root / "m_out", device="cpu")),
        "errormap_obj": (".obj", lambda p: gcls.errormap(np.zeros((4, 3), np.float32), p)),
        "errormap_scene": (".toml", lambda p: gcls.errormap(np.zeros((4, 3), np.float32), p)),
        "calibrate_config": (".toml", lambda p: gcls.calibrate(p, root / "c_out.gcal", device="cpu")),
        "dataset_spec": (".toml", lambda p: gcls.batch.load_spec(p)),
    }
    for name, (ext, call) in apis.items():
        for kind in sys.argv[4].split(","):
            path = {"devzero": "/dev/zero"}.get(kind, str(root / "in" / (kind + ext)))
            try:
                call(path)
                got = ("none", "")
            except (OSError, ValueError) as e:
                got = (type(e).__name__, str(e))
            except BaseException as e:
                got = ("other:" + type(e).__name__, str(e))
            print(json.dumps([name, kind, path] + list(got)), flush=True)
    """
)

PATH_KINDS = ["fifo", "devzero", "directory", "symlink_fifo", "missing", "huge"]


def test_readers_refuse_bad_paths(stack, cal_file, tmp_path):
    inputs = tmp_path / "in"
    inputs.mkdir()
    for ext in (".json", ".toml", ".gcal", ".obj"):
        os.mkfifo(inputs / f"fifo{ext}")
        (inputs / f"directory{ext}").mkdir()
        (inputs / f"symlink_fifo{ext}").symlink_to(inputs / f"fifo{ext}")
        with open(inputs / f"huge{ext}", "wb") as f:  # sparse: 64 MiB of nothing on disk
            f.truncate(64 << 20)
    script = tmp_path / "child.py"
    script.write_text(CHILD)
    before, stack_before = snapshot(tmp_path), snapshot(stack.parent)
    env = dict(os.environ, GCLS_MEMORY_LIMIT_MB="32")
    r = subprocess.run(
        [sys.executable, str(script), str(tmp_path), str(stack), str(cal_file), ",".join(PATH_KINDS)],
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
        cwd=str(tmp_path),
    )
    assert r.returncode == 0, r.stderr[-3000:]
    rows = [json.loads(line) for line in r.stdout.splitlines()]
    assert len(rows) == 10 * len(PATH_KINDS)
    failures = []
    for name, kind, path, exc, msg in rows:
        shown = Path(path).name
        # What the message must say: a FIFO is named as one; /dev/zero is refused as a
        # character device, or, where the call wants a directory or an extension, as the
        # wrong kind of path (either way before a byte is read).
        what = {
            "fifo": ("FIFO",),
            "symlink_fifo": ("FIFO",),
            "devzero": ("character device", "expected a stack directory", "expected a scene file"),
        }.get(kind)
        ok = exc in ("OSError", "ValueError") and shown in msg and (what is None or any(w in msg for w in what))
        if not ok:
            failures.append(f"{name}({kind}): {exc}: {msg}")
    assert not failures, "\n".join(failures)
    assert snapshot(tmp_path) == before
    assert snapshot(stack.parent) == stack_before


# ---------------------------------------------------------------------------------------------
# Arrays: memory limit, broadcast and strided views, dtypes.


def test_memory_limit_honoured_before_allocating(small, stack, monkeypatch):
    import tracemalloc

    f, h, w = small.frames.shape
    monkeypatch.setenv("GCLS_MEMORY_LIMIT_MB", "1")
    # The decode's maps of 320 x 240 px (22 bytes a pixel) are past 1 MiB.
    big = np.zeros((f, 240, 320), np.uint8)
    manifest = dict(small.manifest, camera=dict(small.manifest["camera"], width=320, height=240))
    with pytest.raises(ValueError, match=r"frames: the decode's maps of 320x240 px needs .* of memory, more than the 1.0 MiB"):
        gcls.decode(big, manifest, device="cpu")
    # A broadcast view of one frame: its copy (26 x 320 x 240 bytes) is refused, not made.
    view = np.broadcast_to(big[:1], big.shape)
    tracemalloc.start()
    with pytest.raises(ValueError, match=r"C-contiguous copy of the uint8 frames of shape \(26, 240, 320\) .*broadcast view\) needs"):
        gcls.decode(view, manifest, device="cpu")
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak < view.nbytes // 4
    with pytest.raises(ValueError, match="memory"):
        gcls.decode_stack(stack, device="cpu")
    pts = np.broadcast_to(np.zeros(3, np.float32), (200_000, 3))
    with pytest.raises(ValueError, match="points: a C-contiguous copy"):
        gcls.errormap(pts, stack / "nowhere.obj")
    codes = [np.zeros((240, 320), np.float32)] * 4
    with pytest.raises(ValueError, match="codes: "):
        gcls.calibrate_planes(codes, [0, 1, 2, 3], device="cpu")
    monkeypatch.setenv("GCLS_MEMORY_LIMIT_MB", "lots")
    with pytest.raises(ValueError, match="GCLS_MEMORY_LIMIT_MB"):
        gcls.decode(small.frames, small.manifest, device="cpu")


def test_array_kinds(small):
    frames_before = small.frames.copy()
    # Views that are not C-contiguous but fit the memory: copied once, decoded as their copy.
    kinds = {
        "fortran": np.asfortranarray(small.frames),
        "flipped": small.frames[:, ::-1, :],
        "broadcast": np.broadcast_to(small.frames[:1], small.frames.shape),
    }
    for name, a in kinds.items():
        assert not a.flags.c_contiguous, name
        r = gcls.decode(a, small.manifest, device="cpu")
        ref = gcls.decode(np.ascontiguousarray(a), small.manifest, device="cpu")
        np.testing.assert_array_equal(r.mask, ref.mask, err_msg=name)
    bad = {
        "strided": (small.frames[:, ::2, ::2], r"frames are 80x60 px"),
        "float32": (small.frames.astype(np.float32), r"frames must be a 3-dimensional uint8 or uint16 array .* float32"),
        "int16": (small.frames.astype(np.int16), r"uint8 or uint16 array .* int16"),
        "2-d": (small.frames[0], r"3-dimensional .* shape \[120, 160\]"),
        "empty": (small.frames[:0], r"frames"),
        "list": (small.frames.tolist(), r"uint8 or uint16 array .* list"),
        "uint16_as_8_bits": (small.frames.astype(np.uint16), r"bit_depth is 8"),
    }
    for name, (a, msg) in bad.items():
        manifest = small.manifest
        if name == "uint16_as_8_bits":
            with pytest.raises(ValueError, match=msg):
                gcls.decode(a, manifest, device="cpu", bit_depth=8)
            continue
        with pytest.raises(ValueError, match=msg):
            gcls.decode(a, manifest, device="cpu")
    np.testing.assert_array_equal(small.frames, frames_before)


# ---------------------------------------------------------------------------------------------
# Ctrl-C.


def test_ctrl_c_stops_a_decode_and_leaves_nothing(tmp_path):
    """SIGINT while decode_stack writes its output (sent once its temporary directory exists):
    KeyboardInterrupt, no output, no temporary left, an earlier output kept."""
    # Large enough that the decode outlasts the signal's way to the worker on an idle machine.
    scene = SMALL_RIG.replace("width = 160", "width = 1280").replace("height = 120", "height = 960")
    scene += '[[mesh]]\npart = "plane"\nsize_mm = [400.0, 300.0]\nalbedo = 0.7\n'
    stack = tmp_path / "S"
    gcls.synth(scene, device="cpu", out=stack)
    out_root = tmp_path / "o"
    out_root.mkdir()
    out = out_root / "d"
    gcls.decode_stack(stack, device="cpu", out=out)
    earlier = snapshot(out)

    stop = threading.Event()

    def interrupt_when_writing():
        while not stop.is_set():
            if any(p.name.endswith(".partial") for p in out_root.iterdir()):
                os.kill(os.getpid(), signal.SIGINT)
                return

    watcher = threading.Thread(target=interrupt_when_writing)
    watcher.start()
    try:
        with pytest.raises(KeyboardInterrupt):
            # A slow decode (the widest settling window), so that the signal comes before it ends.
            gcls.decode_stack(stack, device="cpu", out=out, settle_radius_px=64)
    finally:
        stop.set()
        watcher.join()
    assert snapshot(out) == earlier
    assert sorted(p.name for p in out_root.iterdir()) == ["d"]
    # The next call is not stopped by the earlier signal.
    gcls.decode_stack(stack, device="cpu", out=out)
