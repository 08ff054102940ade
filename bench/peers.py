#!/usr/bin/env python3
"""Peer decoders for `gcls bench decode`: time them on the same image stack as gcls.

usage: python3 bench/peers.py --stack DIR --json OUT.json [--gcls-coord FILE.npy]
                              [--repeat N] [--opencv-budget-s S]

DIR holds stack.json ("gcls-stack" v1) plus the PNG frames it lists; frames are found by role,
never by position. What is measured (all wall-clock, time.perf_counter, best of --repeat):
  read_s        cv2.imread(IMREAD_UNCHANGED) of every frame (RGB would become luminance).
  numpy_gcls    a clean whole-image vectorised numpy decoder of the gcls pattern, timed on
                frames already in memory: Gray bits (frame > inverse, or 2*frame > white+black),
                Gray->binary by cumulative XOR from the MSB, line-shift sub-stripe position from
                the first harmonic X1 = sum_k I_k exp(-2 pi i k/p), u_ls = (-arg(X1) p/2pi + w/2)
                mod p, coord = stripe*unit + u_ls; valid where white-black >= 0.03 full scale.
                float32, precomputed cos/sin, half-period symmetry, in-place ufuncs, 1 thread.
                mpix_per_s = W*H / seconds / 1e6 (all axes in the stack decoded).
  opencv_graycode  cv2.structured_light.GrayCodePattern (1-px Gray code, columns+rows, with
                inverses). It cannot read our frames, so its own generate() patterns are resized
                (INTER_NEAREST) to the camera size, camera 2 = camera 1 shifted 16 px, and
                decode(..., DECODE_3D_UNDERWORLD) is timed for the 2 cameras it requires.
                mpix_per_s_per_camera = 2*W*rows / seconds / 1e6. If the full frame would exceed
                --opencv-budget-s (over all repeats) it is timed on the top `rows` rows
                ("cropped_to": [W, rows]) and the rate is taken per pixel (its fixed cost is tiny).
  agreement     with --gcls-coord (float32 (H,W) projector column, NaN invalid): fraction valid
                in both, RMS / max |gcls - numpy| there, fraction differing by > 0.5 px.
Missing numpy / opencv-contrib-python-headless are pip-installed; a peer that still fails gets
"error" in the JSON and the script exits 0. Exit 2: stack dir / manifest missing or malformed.
"""
import argparse, importlib, json, math, os, platform, site, subprocess, sys, time

np = cv2 = None


def die(msg):
    print(f"peers.py: error: {msg}", file=sys.stderr)
    sys.exit(2)


def ensure(mod, pkg):
    """Import mod, pip-installing pkg first if needed. Returns (module, error string)."""
    try:
        return importlib.import_module(mod), None
    except ImportError:
        pass
    errs = []  # plain install first, then user-site fallbacks (PEP 668 systems)
    for extra in ([], ["--user"], ["--user", "--break-system-packages"]):
        try:
            r = subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", *extra, pkg],
                               capture_output=True, text=True, timeout=900)
            if r.returncode == 0:
                break
            errs.append((r.stderr or r.stdout).strip()[-400:])
        except Exception as e:  # noqa: BLE001 - pip missing, timeout, ...
            errs.append(repr(e))
    importlib.invalidate_caches()
    if site.getusersitepackages() not in sys.path:  # a fresh --user site dir is not on the path yet
        sys.path.append(site.getusersitepackages())
    try:
        return importlib.import_module(mod), None
    except ImportError as e:
        return None, f"cannot import {mod} after pip install {pkg}: {e}; pip: {errs[:1]}"


def load_manifest(d):
    path = os.path.join(d, "stack.json")
    if not os.path.isdir(d) or not os.path.isfile(path):
        die(f"no stack manifest at {path}")
    try:
        m = json.load(open(path))
        assert m.get("format") == "gcls-stack", "format is not gcls-stack"
        cam, pat, frames = m["camera"], m["pattern"], m["frames"]
        W, H = int(cam["width"]), int(cam["height"])
        by = {}
        for f in frames:  # key frames by role (unknown roles ignored)
            r = f["role"]
            key = ((r,) if r in ("white", "black") else
                   ("gray", f["axis"], int(f["bit"]), bool(f.get("inverse", False))) if r == "gray"
                   else ("line", f["axis"], int(f["shift"])) if r == "line" else None)
            if key is None:
                continue
            assert key not in by, f"duplicate frame {key}"
            by[key] = os.path.join(d, f["file"])
            assert os.path.isfile(by[key]), f"missing file {by[key]}"
        assert ("white",) in by and ("black",) in by, "white/black frame missing"
        axes = pat["axes"]
        assert len(axes) > 0, "no pattern axes"
        for a in axes:
            n = a["axis"]
            assert n in ("columns", "rows"), f"unknown axis {n}"
            for b in range(int(a["gray_bits"])):
                assert ("gray", n, b, False) in by, f"{n} gray bit {b} missing"
            shifts = sorted(k[2] for k in by if k[:2] == ("line", n))
            assert len(shifts) == int(a["line_shifts"]) >= 3, f"{n}: need line_shifts line frames"
            assert int(a["gray_unit_px"]) > 0 and int(a["line_period_px"]) > 0
        return m, W, H, by
    except (AssertionError, AttributeError, KeyError, TypeError, ValueError) as e:
        die(f"malformed {path}: {e!r}")


def read_frames(by, W, H):
    """Read every frame once -> {key: 2-D uint8/uint16 array}."""
    out = {}
    for key, p in by.items():
        im = cv2.imread(p, cv2.IMREAD_UNCHANGED)
        if im is None:
            die(f"cannot read image {p}")
        if im.ndim == 3:  # BGR(A) -> luminance, same dtype
            lum = 0.0722 * im[..., 0] + 0.7152 * im[..., 1] + 0.2126 * im[..., 2]
            im = np.rint(lum).astype(im.dtype)
        if im.shape != (H, W) or im.dtype not in (np.uint8, np.uint16):
            die(f"{p}: shape {im.shape} {im.dtype}, manifest says {H}x{W} 8/16-bit")
        out[key] = im
    return out


def decode_numpy(fr, axes, full_scale, min_contrast=0.03):
    """Vectorised numpy gcls decoder -> {axis: float32 (H,W) projector coordinate, NaN invalid}."""
    white, black = fr[("white",)], fr[("black",)]
    wide = np.int16 if white.dtype == np.uint8 else np.int32
    invalid = np.subtract(white, black, dtype=wide) < wide(math.ceil(min_contrast * full_scale))
    mid = None
    res = {}
    for a in axes:
        n, bits = a["axis"], int(a["gray_bits"])
        unit, p, w = float(a["gray_unit_px"]), int(a["line_period_px"]), float(a["line_width_px"])
        # Gray code -> binary stripe index (Horner, cumulative XOR from the MSB down).
        stripe = acc = None
        for b in range(bits - 1, -1, -1):
            f, inv = fr[("gray", n, b, False)], fr.get(("gray", n, b, True))
            if inv is None and mid is None:
                mid = np.add(white, black, dtype=np.int32)
            g = np.greater(f, inv) if inv is not None else np.greater(np.multiply(f, 2, dtype=np.int32), mid)
            if acc is None:
                acc, stripe = g, g.astype(np.uint16)
            else:
                np.logical_xor(acc, g, out=acc)
                np.left_shift(stripe, 1, out=stripe)
                np.add(stripe, acc, out=stripe)
        # First harmonic of the line frames: C = sum I_k cos, S = sum I_k sin (phi_k = 2 pi k/p).
        lines = {k[2]: im for k, im in fr.items() if k[:2] == ("line", n)}
        C = np.zeros(white.shape, np.float32)
        S = np.zeros(white.shape, np.float32)
        tmp = np.empty_like(C)
        h = p // 2
        if p % 2 == 0 and sorted(lines) == list(range(p)):
            terms = [(k, np.subtract(lines[k], lines[k + h], dtype=wide)) for k in range(h)]
        else:  # generic shifts (odd period or non-contiguous shifts)
            terms = list(lines.items())
        for k, d in terms:
            for dst, coef in ((C, math.cos(2 * math.pi * k / p)), (S, math.sin(2 * math.pi * k / p))):
                if abs(coef - 1.0) < 1e-12:
                    np.add(dst, d, out=dst)
                elif abs(coef) > 1e-9:  # zero coefficients skipped
                    np.add(dst, np.multiply(d, np.float32(coef), out=tmp), out=dst)
        # -arg(X1) = atan2(S, C) since X1 = C - iS.  u_ls = (atan2(S,C) p/2pi + w/2) mod p.
        u = np.arctan2(S, C, out=C)
        np.multiply(u, np.float32(p / (2 * math.pi)), out=u)
        np.add(u, np.float32(w / 2), out=u)
        np.add(u, np.float32(p), out=u, where=u < 0)
        np.subtract(u, np.float32(p), out=u, where=u >= p)
        np.add(u, np.multiply(stripe, np.float32(unit), out=tmp), out=u)
        np.copyto(u, np.float32(np.nan), where=invalid)
        res[n] = u
    return res


def bench_numpy(fr, axes, full_scale, W, H, repeat):
    best, coords = float("inf"), None
    for _ in range(repeat):
        coords, t = None, time.perf_counter()
        coords = decode_numpy(fr, axes, full_scale)
        best = min(best, time.perf_counter() - t)
    valid = float(np.mean(np.isfinite(next(iter(coords.values()))))) if coords else 0.0
    try:  # SIMD matters: np.arctan2 (most of the time) is only vectorised on some CPUs
        from numpy._core._multiarray_umath import __cpu_features__ as cf
        simd = [k for k in ("AVX2", "AVX512F", "AVX512_SKX", "ASIMD", "SVE") if cf.get(k)]
    except ImportError:
        simd = None
    return {"seconds": best, "mpix_per_s": W * H / best / 1e6, "numpy_version": np.__version__,
            "cpu_simd": simd, "axes": [a["axis"] for a in axes], "valid_fraction": valid,
            "repeat": repeat, "threads": 1}, coords


def bench_opencv(pw, ph, W, H, repeat, budget_s):
    sl = cv2.structured_light
    pat = sl.GrayCodePattern.create(pw, ph)
    ok, imgs = pat.generate()
    assert ok and len(imgs) == pat.getNumberOfPatternImages(), "GrayCodePattern.generate failed"
    blk, wht = pat.getImagesForShadowMasks(np.zeros((ph, pw), np.uint8), np.zeros((ph, pw), np.uint8))

    def cams(rows):
        def cam(im):
            return np.ascontiguousarray(cv2.resize(im, (W, H), interpolation=cv2.INTER_NEAREST)[:rows])
        c1 = [cam(im) for im in imgs]
        c2 = [np.ascontiguousarray(np.roll(im, 16, axis=1)) for im in c1]
        return c1, c2, cam(blk), cam(wht)

    def run(c1, c2, b, w):
        t = time.perf_counter()
        r = pat.decode([c1, c2], blackImages=[b, b], whiteImages=[w, w], flags=sl.DECODE_3D_UNDERWORLD)
        return time.perf_counter() - t, r

    probe_rows = min(H, 128)
    tp, _ = run(*cams(probe_rows))
    per_px = tp / (2 * W * probe_rows)
    rows = min(H, max(probe_rows, int(budget_s / repeat / (per_px * 2 * W))))
    data = cams(rows)
    best, res, spent, runs = float("inf"), None, 0.0, 0
    while runs < repeat and (runs == 0 or spent + best <= budget_s):  # stop repeating at budget
        res = None
        dt, res = run(*data)
        best, spent, runs = min(best, dt), spent + dt, runs + 1
    disp = res[1] if isinstance(res, tuple) else res
    rate = 2 * W * rows / best
    return {"version": cv2.__version__, "seconds": best, "mpix_per_s_per_camera": rate / 1e6,
            "cropped_to": None if rows == H else [W, rows],
            "extrapolated_full_frame_pair_s": 2 * W * H / rate,
            "projector": [pw, ph], "pattern_images": len(imgs), "cameras": 2,
            "flags": "DECODE_3D_UNDERWORLD", "runs": runs, "cv_threads": cv2.getNumThreads(),
            "disparity_nonzero_fraction": None if disp is None else float(np.count_nonzero(disp) / disp.size),
            "note": "OpenCV's own 1-px Gray patterns resized to camera size; camera 2 = camera 1 "
                    "shifted 16 px; rate counts pixels of both cameras; a crop's per-pixel rate "
                    "runs ~15% above the full frame's (cache)"}


def agreement(path, coords, W, H):
    g = np.load(path).astype(np.float32, copy=False)
    if g.shape != (H, W):
        return {"error": f"{path}: shape {g.shape}, expected {(H, W)}"}
    if "columns" not in coords:
        return {"error": "stack has no columns axis to compare with"}
    n = coords["columns"]
    gv, nv = np.isfinite(g), np.isfinite(n)
    both = gv & nv
    d, nb = np.abs(g[both] - n[both]).astype(np.float64), int(both.sum())
    return {"file": path, "valid_both_fraction": nb / g.size,
            "valid_gcls_only_fraction": float((gv & ~nv).sum() / g.size),
            "valid_numpy_only_fraction": float((nv & ~gv).sum() / g.size),
            "rms_px": float(np.sqrt(np.mean(d * d))) if nb else None,
            "max_abs_px": float(d.max()) if nb else None,
            "frac_over_0p5px": float((d > 0.5).sum() / nb) if nb else None}


def cpu_model():
    try:
        return next(ln.split(":", 1)[1].strip() for ln in open("/proc/cpuinfo")
                    if ln.lower().startswith(("model name", "cpu model", "hardware")))
    except (OSError, StopIteration):
        return platform.processor() or platform.machine()


def main():
    global np, cv2
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--stack", required=True)
    ap.add_argument("--json", required=True)
    ap.add_argument("--gcls-coord")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--opencv-budget-s", type=float, default=30.0,
                    help="max seconds for all timed OpenCV decodes; crop rows to fit")
    a = ap.parse_args()
    a.repeat = max(1, a.repeat)
    m, W, H, by = load_manifest(a.stack)
    axes = m["pattern"]["axes"]
    out = {"machine": {"cpu": cpu_model(), "cores": os.cpu_count(), "python": platform.python_version()},
           "stack": {"dir": os.path.abspath(a.stack), "width": W, "height": H, "frames": len(by),
                     "bit_depth": m["camera"].get("bit_depth"), "axes": [x["axis"] for x in axes]}}
    np, err = ensure("numpy", "numpy")
    if np is not None:
        cv2, err = ensure("cv2", "opencv-contrib-python-headless")
    coords = None
    if cv2 is None:  # cannot even read the PNGs: every peer fails
        out["numpy_gcls"], out["opencv_graycode"] = {"error": err}, {"error": err}
    else:
        t = time.perf_counter()
        fr = read_frames(by, W, H)
        out["read_s"] = time.perf_counter() - t
        full = 255 if fr[("white",)].dtype == np.uint8 else 65535
        if m["camera"].get("bit_depth") not in (None, 8, 16):
            full = 2 ** int(m["camera"]["bit_depth"]) - 1
        try:
            out["numpy_gcls"], coords = bench_numpy(fr, axes, full, W, H, a.repeat)
        except Exception as e:  # noqa: BLE001
            out["numpy_gcls"] = {"error": repr(e)}
        del fr
        try:
            if not hasattr(cv2, "structured_light"):
                raise RuntimeError(f"cv2 {cv2.__version__} has no structured_light "
                                   "(needs opencv-contrib-python-headless)")
            pj = m["pattern"]["projector"]
            out["opencv_graycode"] = bench_opencv(int(pj["width"]), int(pj["height"]), W, H,
                                                  a.repeat, a.opencv_budget_s)
        except Exception as e:  # noqa: BLE001
            out["opencv_graycode"] = {"error": repr(e), "version": cv2.__version__}
    if a.gcls_coord:
        try:
            out["agreement"] = agreement(a.gcls_coord, coords, W, H) if coords else \
                {"error": "numpy decoder did not run"}
        except Exception as e:  # noqa: BLE001
            out["agreement"] = {"error": repr(e)}
    with open(a.json, "w") as f:
        json.dump(out, f, indent=2)

    def row(name, d, rate_key, note):
        print(f"{name:<16} {'-':>9} {'-':>9}  ERROR: {d['error'][:110]}" if "error" in d else
              f"{name:<16} {d['seconds']:9.3f} {d[rate_key]:9.2f}  {note(d)}")
    print(f"stack {W}x{H}, {len(by)} frames; {out['machine']['cpu']}, {os.cpu_count()} cores")
    print(f"{'peer':<16} {'seconds':>9} {'Mpix/s':>9}  note")
    if "read_s" in out:
        print(f"{'read PNGs':<16} {out['read_s']:9.3f} {W * H / out['read_s'] / 1e6:9.2f}  "
              f"all {len(by)} frames (rate per camera frame set)")
    row("numpy gcls", out["numpy_gcls"], "mpix_per_s", lambda d: f"numpy {d['numpy_version']}, "
        f"1 thread, valid {100 * d['valid_fraction']:.1f}%, simd {d['cpu_simd']}")
    row("opencv graycode", out["opencv_graycode"], "mpix_per_s_per_camera",
        lambda d: f"cv {d['version']}, per camera px (2 cams), " +
        (f"crop {d['cropped_to'][0]}x{d['cropped_to'][1]}" if d["cropped_to"] else "full frame"))
    ag = out.get("agreement")
    if ag and "error" in ag:
        print(f"agreement: ERROR {ag['error']}")
    elif ag and ag["rms_px"] is not None:
        print(f"agreement gcls vs numpy: valid both {100 * ag['valid_both_fraction']:.2f}%, rms "
              f"{ag['rms_px']:.4f} px, max {ag['max_abs_px']:.3f} px, "
              f">0.5 px {100 * ag['frac_over_0p5px']:.3f}%")
    return 0


if __name__ == "__main__":
    sys.exit(main())
