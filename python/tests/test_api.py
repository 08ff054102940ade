"""The numpy API against the CLI (bit for bit), the truth (round trip) and bad input."""

from __future__ import annotations

import json
import threading
import time

import numpy as np
import pytest

import gcls
from conftest import GAUGE_SCENE, bits, devices, plane_scene, read_png, run_cli

# Decode of a noisy synthetic scan against the exact truth (round trip): the per-pixel noise of
# the small rig is a few hundredths of a projector px, so the RMS error over valid pixels stays
# well below 0.1 px, and the mask may drop edges and shadows but keeps most lit pixels.
ROUND_TRIP_RMS_PX = 0.1
ROUND_TRIP_VALID_OF_LIT = 0.8
# World points from the exact truth against the scene's own mesh: float32 round-off of
# positions of a few hundred mm (about 3e-5 mm), far below 1 um.
TRUTH_TO_MESH_MM = 1e-3


def _assert_maps_equal(cli_dir, result: gcls.DecodeResult):
    for axis, maps in result.axes.items():
        for name, arr in (("coord", maps.coord_px), ("sigma", maps.sigma_px)):
            ref = np.load(cli_dir / f"{axis}_{name}.npy")
            assert ref.shape == arr.shape and ref.dtype == arr.dtype
            np.testing.assert_array_equal(bits(ref), bits(arr), err_msg=f"{axis}_{name}")
        np.testing.assert_array_equal(np.load(cli_dir / f"{axis}_stripe.npy"), maps.stripe)
    np.testing.assert_array_equal(read_png(cli_dir / "mask.png"), result.mask)


# ---------------------------------------------------------------------------------------------
# CLI parity.


def test_synth_matches_cli_bit_for_bit(gauge_stack, gauge_toml):
    s = gcls.synth(gauge_toml, device="cpu")
    manifest = json.loads((gauge_stack / "stack.json").read_text())
    assert s.manifest == manifest
    assert s.frames.shape == (len(manifest["frames"]), 120, 160) and s.frames.dtype == np.uint8
    for i, entry in enumerate(manifest["frames"]):
        np.testing.assert_array_equal(read_png(gauge_stack / entry["file"]), s.frames[i], err_msg=entry["file"])
    truth = gauge_stack / "truth"
    np.testing.assert_array_equal(bits(np.load(truth / "xyz.npy")), bits(s.truth["xyz_mm"]))
    np.testing.assert_array_equal(bits(np.load(truth / "normal.npy")), bits(s.truth["normal"]))
    np.testing.assert_array_equal(bits(np.load(truth / "height.npy")), bits(s.truth["height_mm"]))
    np.testing.assert_array_equal(bits(np.load(truth / "projector_u.npy")), bits(s.truth["projector_u_px"]))
    np.testing.assert_array_equal(bits(np.load(truth / "projector_v.npy")), bits(s.truth["projector_v_px"]))
    np.testing.assert_array_equal(read_png(truth / "mask.png"), s.truth["mask"])


def test_synth_dict_and_text_equal_file(gauge_toml):
    import tomllib

    a = gcls.synth(gauge_toml, device="cpu")
    b = gcls.synth(GAUGE_SCENE, device="cpu")
    c = gcls.synth(tomllib.loads(GAUGE_SCENE), device="cpu")
    np.testing.assert_array_equal(a.frames, b.frames)
    np.testing.assert_array_equal(a.frames, c.frames)


@pytest.mark.parametrize("device", devices())
def test_decode_matches_cli_bit_for_bit(tmp_path, gcls_bin, gauge_stack, device):
    cli = tmp_path / "cli"
    run_cli(gcls_bin, "decode", gauge_stack, "-o", cli, device=device)
    manifest = json.loads((gauge_stack / "stack.json").read_text())
    frames = np.stack([read_png(gauge_stack / e["file"]) for e in manifest["frames"]])
    in_memory = gcls.decode(frames, manifest, device=device)
    _assert_maps_equal(cli, in_memory)
    from_files = gcls.decode_stack(gauge_stack, device=device)
    _assert_maps_equal(cli, from_files)
    summary = json.loads((cli / "summary.json").read_text())
    assert in_memory.summary["counts"] == summary["counts"]
    assert in_memory.summary["device"] == summary["device"]


@pytest.mark.parametrize("device", devices())
def test_decode_thresholds_match_cli(tmp_path, gcls_bin, gauge_stack, device):
    cli = tmp_path / "cli"
    run_cli(gcls_bin, "decode", gauge_stack, "-o", cli, "--min-contrast", "40", "--gray-edge-blur", "0.8", device=device)
    r = gcls.decode_stack(gauge_stack, device=device, min_contrast_lsb=40, gray_edge_blur_px=0.8)
    _assert_maps_equal(cli, r)
    assert r.summary["thresholds"]["min_contrast_lsb"] == 40


@pytest.mark.parametrize("device", devices())
def test_decode_boundary_and_mixed_thresholds(tmp_path, gcls_bin, gauge_stack, device):
    cli = tmp_path / "cli"
    run_cli(gcls_bin, "decode", gauge_stack, "-o", cli, "--mixed-max-chi2", "30", device=device)
    r = gcls.decode_stack(gauge_stack, device=device, mixed_max_chi2=30)
    _assert_maps_equal(cli, r)
    # Without the far-bit check every stripe move the default allows is still allowed, so no
    # pixel the default keeps is lost.
    default = gcls.decode_stack(gauge_stack, device=device)
    loose = gcls.decode_stack(gauge_stack, device=device, switch_far_ratio=0.0)
    assert not np.any(default.valid & ~loose.valid)
    with pytest.raises(ValueError, match="switch_far_ratio"):
        gcls.decode_stack(gauge_stack, device=device, switch_far_ratio=-1.0)
    # Settling only adds valid pixels, and the CLI's --settle-radius is settle_radius_px.
    unsettled = tmp_path / "unsettled"
    run_cli(gcls_bin, "decode", gauge_stack, "-o", unsettled, "--settle-radius", "0", device=device)
    off = gcls.decode_stack(gauge_stack, device=device, settle_radius_px=0)
    _assert_maps_equal(unsettled, off)
    assert off.summary["settled_pixels"] == 0
    assert not np.any(off.valid & ~default.valid)
    assert default.valid.sum() - off.valid.sum() == default.summary["settled_pixels"]
    with pytest.raises(ValueError, match="settle_radius_px"):
        gcls.decode_stack(gauge_stack, device=device, settle_radius_px=1.5)


def test_gray_edge_level_measured_and_given(tmp_path, gcls_bin):
    # Without inverse frames and a projector gamma of 2.2 the decode measures the Gray edge
    # level well below 0.5 and uses it; the CLI, the file path and the in-memory path agree.
    scene = plane_scene(0.0, "[patterns]\ninverse = false\n[light]\nprojector_gamma = 2.2\n")
    stack = tmp_path / "s"
    (tmp_path / "scene.toml").write_text(scene)
    run_cli(gcls_bin, "synth", tmp_path / "scene.toml", "-o", stack, device="cpu")
    cli = tmp_path / "d"
    run_cli(gcls_bin, "decode", stack, "-o", cli, device="cpu")
    level = json.loads((cli / "summary.json").read_text())["gray_edge_level"]
    assert 0.2 < level["measured"] < 0.35 and level["used"] == level["measured"], level
    r = gcls.decode_stack(stack, device="cpu")
    _assert_maps_equal(cli, r)
    assert r.summary["gray_edge_level"]["used"] == level["used"]
    given = gcls.decode_stack(stack, device="cpu", gray_edge_level=0.5)
    assert given.summary["gray_edge_level"] is None
    assert gcls.decode_stack(stack, device="cpu", gray_edge_level="auto").summary["gray_edge_level"]["used"] == level["used"]
    manifest = json.loads((stack / "stack.json").read_text())
    frames = np.stack([read_png(stack / e["file"]) for e in manifest["frames"]])
    mem = gcls.decode(frames, manifest, device="cpu")
    assert mem.summary["gray_edge_level"]["used"] == level["used"]
    np.testing.assert_array_equal(mem.mask, r.mask)
    with pytest.raises(ValueError, match="gray_edge_level"):
        gcls.decode_stack(stack, device="cpu", gray_edge_level=1.5)


def test_patterns_match_cli(tmp_path, gcls_bin):
    out = tmp_path / "p"
    run_cli(gcls_bin, "patterns", "--projector", "64x40", "--axes", "columns,rows", "--period", "4", "-o", out)
    p = gcls.patterns(projector=(64, 40), axes=("columns", "rows"), period=4, device="cpu")
    listed = json.loads((out / "patterns.json").read_text())
    assert p.pattern == listed["pattern"]
    assert p.frames.shape == (len(listed["frames"]), 40, 64)
    for i, entry in enumerate(listed["frames"]):
        assert {k: v for k, v in entry.items() if k != "file"} == p.roles[i]
        np.testing.assert_array_equal(read_png(out / entry["file"]), p.frames[i], err_msg=entry["file"])
    for d in devices()[1:]:
        np.testing.assert_array_equal(gcls.patterns(projector=(64, 40), axes="columns,rows", period=4, device=d).frames, p.frames)


def test_decode_of_a_non_contiguous_view_equals_the_copy(gauge_stack):
    s = gcls.synth(GAUGE_SCENE, device="cpu")
    wide = np.zeros(s.frames.shape[:2] + (2 * s.frames.shape[2],), np.uint8)
    wide[:, :, ::2] = s.frames
    view = wide[:, :, ::2]
    assert not view.flags.c_contiguous
    a = gcls.decode(view, s.manifest, device="cpu")
    b = gcls.decode(s.frames, s.manifest, device="cpu")
    np.testing.assert_array_equal(bits(a["columns"].coord_px), bits(b["columns"].coord_px))


# ---------------------------------------------------------------------------------------------
# Round trip: patterns -> synth -> decode -> truth.


@pytest.mark.parametrize("device", devices())
def test_round_trip_patterns_synth_decode_truth(device):
    pats = gcls.patterns(projector=(1920, 1080), axes=("columns", "rows"), period=8, device=device)
    scene = {
        "seed": 5,
        "supersampling": 1,
        "rig": {"preset": "paper", "camera": {"width": 160, "height": 120, "focal_px": [2970.85, 2970.85]}},
        "patterns": {"axes": ["columns", "rows"], "period_px": 8},
        "mesh": [{"part": "plane", "size_mm": [400.0, 300.0], "albedo": 0.5}, {"part": "stepped", "albedo": 0.8}],
    }
    s = gcls.synth(scene, device=device)
    assert s.frames.shape[0] == pats.frames.shape[0]
    # The synthesized frames come in the pattern set's projection order: the Patterns object
    # is their manifest.
    r = gcls.decode(s.frames, pats, device=device)
    same = gcls.decode(s.frames, s.manifest, device=device)
    np.testing.assert_array_equal(bits(r["columns"].coord_px), bits(same["columns"].coord_px))
    lit = (s.truth["mask"] & 7) == 7
    for axis, truth in (("columns", s.truth["projector_u_px"]), ("rows", s.truth["projector_v_px"])):
        ok = r.valid & lit
        assert ok.sum() >= ROUND_TRIP_VALID_OF_LIT * lit.sum(), (axis, ok.sum(), lit.sum())
        err = r[axis].coord_px[ok] - truth[ok]
        rms = float(np.sqrt(np.mean(err.astype(np.float64) ** 2)))
        assert rms < ROUND_TRIP_RMS_PX, (axis, rms)
    assert set(r.mask_reasons.values()) >= {"valid", "no_signal"}


# ---------------------------------------------------------------------------------------------
# Calibration, measurement, error maps.


@pytest.fixture(scope="module")
def planes(tmp_path_factory, gcls_bin):
    """Plane stacks at 0, 10, 20 and 5 mm (the last one to measure), by the CLI."""
    root = tmp_path_factory.mktemp("planes")
    out = {}
    for h in (0, 10, 20, 5):
        scene = root / f"plane{h}.toml"
        scene.write_text(plane_scene(float(h)))
        run_cli(gcls_bin, "synth", scene, "-o", root / f"plane{h}")
        out[h] = root / f"plane{h}"
    cfg = root / "calib.toml"
    cfg.write_text(
        'axis = "columns"\n'
        + "".join(f'[[plane]]\nstack = "plane{h}"\nheight_mm = {h}.0\nxyz = "plane{h}/truth/xyz.npy"\n' for h in (0, 10, 20))
    )
    return root, out, cfg


@pytest.mark.parametrize("device", devices())
def test_calibrate_measure_match_cli(tmp_path, gcls_bin, planes, device):
    root, stacks, cfg = planes
    run_cli(gcls_bin, "calibrate", cfg, "-o", tmp_path / "cli.gcal", device=device)
    cal, summary = gcls.calibrate(cfg, tmp_path / "py.gcal", device=device)
    ref = gcls.Calibration.read(tmp_path / "cli.gcal")
    for name in ("d_px", "s_mm", "code_ref_px", "residual_mm"):
        np.testing.assert_array_equal(bits(getattr(ref, name)), bits(getattr(cal, name)), err_msg=name)
    np.testing.assert_array_equal(ref.reason, cal.reason)
    np.testing.assert_array_equal(bits(ref.x0_mm), bits(cal.x0_mm))
    assert summary["valid_fraction"] == pytest.approx(cal.valid_fraction)

    # In memory: the decoded codes of the planes, fitted without files, give the same fit.
    codes, xyz = [], []
    for h in (0, 10, 20):
        r = gcls.decode_stack(stacks[h], device=device)
        codes.append(np.where(r.valid, r["columns"].coord_px, np.float32(np.nan)).astype(np.float32))
        xyz.append(np.load(stacks[h] / "truth" / "xyz.npy"))
    mem = gcls.calibrate_planes(codes, [0, 10, 20], axis="columns", xyz=xyz, device=device)
    np.testing.assert_array_equal(bits(ref.d_px), bits(mem.d_px))
    np.testing.assert_array_equal(bits(ref.s_mm), bits(mem.s_mm))

    # Measurement of the 5 mm plane: the CLI, measure_stack and the in-memory measure agree.
    run_cli(gcls_bin, "measure", stacks[5], "--calib", tmp_path / "cli.gcal", "-o", tmp_path / "m_cli", device=device)
    m_files = gcls.measure_stack(stacks[5], tmp_path / "cli.gcal", tmp_path / "m_py", device=device)
    s5 = gcls.synth(plane_scene(5.0), device="cpu")
    m_mem = gcls.measure(s5.frames, s5.manifest, ref, device=device)
    cli_h = np.load(tmp_path / "m_cli" / "height.npy")
    np.testing.assert_array_equal(bits(cli_h), bits(m_files.height_mm))
    np.testing.assert_array_equal(bits(cli_h), bits(m_mem.height_mm))
    np.testing.assert_array_equal(bits(np.load(tmp_path / "m_cli" / "xyz.npy")), bits(m_mem.xyz_mm))
    valid = m_mem.mask == 0
    assert valid.mean() > 0.5
    assert abs(float(np.nanmean(m_mem.height_mm[valid])) - 5.0) < 0.05
    pts = m_mem.points()
    assert pts.shape[1] == 3 and len(pts) == int((valid & np.isfinite(m_mem.xyz_mm).all(axis=2)).sum())

    # The error map of the measured points against the plane's mesh, as `gcls errormap` of the
    # measure directory gives it (one value per camera pixel, NaN without a point).
    scene5 = root / "plane5.toml"
    run_cli(gcls_bin, "errormap", tmp_path / "m_cli", "--mesh", scene5, "-o", tmp_path / "e_cli")
    errors, stats = gcls.errormap(m_mem.xyz_mm, scene5)
    np.testing.assert_array_equal(bits(np.load(tmp_path / "e_cli" / "errors.npy")), bits(errors))
    assert stats["count"] == json.loads((tmp_path / "e_cli" / "errormap.json").read_text())["count"]


def test_errormap_of_truth_is_zero(tmp_path, gauge_toml):
    s = gcls.synth(gauge_toml, device="cpu")
    errors, stats = gcls.errormap(s.truth["xyz_mm"], gauge_toml)
    assert errors.shape == (120, 160)
    hit = np.isfinite(s.truth["xyz_mm"]).all(axis=2)
    assert np.isfinite(errors[hit]).all() and np.isnan(errors[~hit]).all()
    assert np.abs(errors[hit]).max() < TRUTH_TO_MESH_MM
    assert stats["count"] == int(hit.sum())
    flat, _ = gcls.errormap(s.truth["xyz_mm"][hit], gauge_toml)
    np.testing.assert_array_equal(bits(flat), bits(errors[hit]))


# ---------------------------------------------------------------------------------------------
# The GIL.


def test_gil_released_during_decode():
    """A Python thread keeps running while another decodes: the longest pause of a ticking
    loop stays well below one decode's duration (with the GIL held it would span a decode)."""
    s = gcls.synth(GAUGE_SCENE, device="cpu")
    frames = np.ascontiguousarray(np.tile(s.frames, (1, 8, 8)))  # 1280 x 960
    manifest = dict(s.manifest, camera=dict(s.manifest["camera"], width=1280, height=960))
    gcls.decode(frames, manifest, device="cpu")
    done = threading.Event()
    spans = []

    def work():
        for _ in range(3):
            t = time.perf_counter()
            gcls.decode(frames, manifest, device="cpu")
            spans.append(time.perf_counter() - t)
        done.set()

    th = threading.Thread(target=work)
    last, longest = time.perf_counter(), 0.0
    th.start()
    while not done.is_set():
        now = time.perf_counter()
        longest = max(longest, now - last)
        last = now
        time.sleep(0.001)
    th.join()
    assert longest < 0.5 * min(spans), (longest, spans)


# ---------------------------------------------------------------------------------------------
# Bad input: ValueError for shapes, dtypes and parameters, OSError for files.


@pytest.fixture(scope="module")
def small():
    s = gcls.synth(GAUGE_SCENE, device="cpu")
    return s.frames, s.manifest


@pytest.mark.parametrize(
    "make, message",
    [
        (lambda f: f.astype(np.float32), "uint8 or uint16"),
        (lambda f: f.astype(np.int16), "uint8 or uint16"),
        (lambda f: f.astype(np.uint32), "uint8 or uint16"),
        (lambda f: f[0], "3-dimensional"),
        (lambda f: f[None], "3-dimensional"),
        (lambda f: f.tolist(), "3-dimensional"),
        (lambda f: f[:-1], "frames given, the manifest lists"),
        (lambda f: f[:, :-1], "the manifest's camera is 160x120"),
        (lambda f: f[:, :, :100], "the manifest's camera is 160x120"),
        (lambda f: f[:0], "no frames"),
        (lambda f: f.astype(np.uint16), "bit_depth is 8"),
    ],
)
def test_decode_rejects_bad_frames(small, make, message):
    frames, manifest = small
    with pytest.raises(ValueError, match=message):
        gcls.decode(make(frames), manifest, device="cpu")


def test_decode_rejects_uint8_for_a_wide_camera(small):
    frames, manifest = small
    m = dict(manifest, camera=dict(manifest["camera"], bit_depth=12))
    with pytest.raises(ValueError, match="bit_depth is 12"):
        gcls.decode(frames, m, device="cpu")
    # uint16 frames of a 12-bit camera decode.
    r = gcls.decode(frames.astype(np.uint16) * 16, m, device="cpu")
    assert r.summary["valid_fraction"] > 0.5


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"min_contrast_lsb": -1.0}, "min_contrast_lsb"),
        ({"read_noise_lsb": float("nan")}, "read_noise_lsb"),
        ({"saturation_lsb": "high"}, "saturation_lsb"),
        ({"bogus_threshold": 1.0}, "unknown decode threshold 'bogus_threshold'"),
        ({"device": "tpu"}, "device"),
    ],
)
def test_decode_rejects_bad_parameters(small, kwargs, message):
    frames, manifest = small
    kwargs.setdefault("device", "cpu")
    with pytest.raises(ValueError, match=message):
        gcls.decode(frames, manifest, **kwargs)


def test_bad_manifests(small, tmp_path):
    frames, manifest = small
    with pytest.raises(ValueError, match="expected 'gcls-stack'"):
        gcls.decode(frames, dict(manifest, format="other"), device="cpu")
    dup = dict(manifest, frames=[manifest["frames"][0]] * len(manifest["frames"]))
    with pytest.raises(ValueError, match="repeats role"):
        gcls.decode(frames, dup, device="cpu")
    with pytest.raises(ValueError, match="roles_or_manifest"):
        gcls.decode(frames, 42, device="cpu")
    with pytest.raises(OSError, match="missing.json"):
        gcls.decode(frames, tmp_path / "missing.json", device="cpu")


def test_bad_files_raise_oserror(tmp_path, small):
    with pytest.raises(OSError, match="nowhere"):
        gcls.decode_stack(tmp_path / "nowhere", device="cpu")
    with pytest.raises(OSError, match="missing.toml"):
        gcls.synth(tmp_path / "missing.toml", device="cpu")
    with pytest.raises(OSError, match="missing.gcal"):
        gcls.Calibration.read(tmp_path / "missing.gcal")
    with pytest.raises(OSError, match="missing.obj"):
        gcls.errormap(np.zeros((3, 3), np.float32), tmp_path / "missing.obj")
    # A file that is there but does not parse is a bad value, as for json and tomllib.
    bad = tmp_path / "bad.gcal"
    bad.write_bytes(b"not a calibration")
    with pytest.raises(ValueError, match="bad.gcal"):
        gcls.Calibration.read(bad)
    scene = tmp_path / "bad.toml"
    scene.write_text('[rig]\npreset = "paper"\n[[mesh]]\npart = "cube"\n')
    with pytest.raises(ValueError, match="bad.toml"):
        gcls.synth(scene, device="cpu")


def test_bad_parameters_elsewhere(small):
    with pytest.raises(ValueError, match="axes"):
        gcls.patterns(projector=(64, 40), axes=("diagonal",), device="cpu")
    with pytest.raises(ValueError):
        gcls.patterns(projector=(64, 40), period=0, device="cpu")
    with pytest.raises(ValueError, match="bogus"):
        gcls.synth({"rig": {"preset": "paper"}, "bogus": 1}, device="cpu")
    with pytest.raises(ValueError, match="last dimension of 3"):
        gcls.errormap(np.zeros((4, 2), np.float32), "x.obj")
    with pytest.raises(ValueError, match="float32"):
        gcls.errormap(np.zeros((4, 3), np.float64), "x.obj")
    c = np.zeros((4, 5), np.float32)
    with pytest.raises(ValueError, match="same camera size"):
        gcls.calibrate_planes([c, c, np.zeros((4, 6), np.float32)], [0, 1, 2], device="cpu")
    with pytest.raises(ValueError, match="height 0 mm"):
        gcls.calibrate_planes([c, c, c], [1, 2, 3], device="cpu")
    with pytest.raises(ValueError, match="float32"):
        gcls.calibrate_planes([c, c, c.astype(np.float64)], [0, 1, 2], device="cpu")
