#!/usr/bin/env python3
"""Peer renderers for `gcls bench synth`: time Embree and Mitsuba 3 on the same scene as gcls.

usage: python3 bench/peers_synth.py --scene-dir DIR --out OUT.json [--budget-s S] [--frames N]
                                    [--crop WxH] [--venv DIR] [--no-apt]
       python3 bench/peers_synth.py --make-test-scene DIR [--camera WxH] [--triangles N]

DIR is what `gcls bench synth --export DIR` writes: mesh.obj (world mm, Z up, 1-based `f a b c`),
rig.json (camera/projector pinholes, OpenCV lens frames: x right, y down, z forward, given as world
axes + origin; pixel (i,j) covers [i,i+1)x[j,j+1), ray of (u,v) is ((u-cx)/fx, (v-cy)/fy, 1)) and
the 8-bit projector frames it lists. Everything is wall-clock (time.perf_counter).
  embree   embreex (Embree 4 bindings; the brief said Embree 2 - the current wheel is Embree 4 with
           the same pyembree API). build_s = EmbreeScene + TriangleMesh + the commit that the first
           run() triggers (BVH build uses TBB, all cores). One primary ray per camera pixel centre,
           then for every hit one occlusion ray towards the projector origin (origin nudged 0.01 mm
           along the shadow ray, tfar just short of the projector). EmbreeScene.run() loops
           rtcIntersect1/rtcOccluded1 holding the GIL, so threads do not help: rays are cast
           once in-process (1 thread) and once in os.cpu_count() forked workers; the main keys
           hold the faster of the two ("mode"), both are kept. Ray generation is not timed.
           mrays_per_s = (primary + shadow rays) / (primary_s + shadow_s) / 1e6; per thread count
           (by_threads) also cpu_s, the casting processes' CPU time (time.process_time around
           each run() call, summed over workers), and mrays_per_cpu_s: a rate that a machine
           shared with other work does not dilute.
  mitsuba  mitsuba 3, variant llvm_ad_rgb (Dr.Jit's LLVM backend needs a libLLVM it can compile
           with: each candidate is probed in a subprocess because a bad one aborts the process,
           by rendering the benchmark's kind of scene on a tiny rig with an empty kernel cache;
           LLVM <= 15 dies on `fminimum` with drjit 1.5, so as root Debian's libllvm19 is
           apt-installed first when no libLLVM >= 16 is present, unless --no-apt). Fallback scalar_rgb is reported
           in errors.mitsuba_variant. Scene: the mesh as binary PLY (face normals), diffuse 0.8,
           perspective sensor at the camera pose, projector emitter (nearest-filtered raw
           bitmap) at the projector pose, path integrator max_depth 2 (direct light only),
           independent sampler with rig spp, luminance film. Frames differ only by the projector
           texture (params.update()); each frame is update + render + copy to numpy.
           first_frame_s includes JIT compilation (Dr.Jit also keeps an on-disk kernel cache in
           ~/.drjit, so a repeated run compiles less). per_frame_s = mean of the later frames.
           Frames stop when --budget-s (from script start) would be exceeded.
  validation  a low-res copy of the camera (same fov, <= 320 px wide, stratified sampler without
           jitter = pixel centres) rendered by Mitsuba with a white and the first pattern frame:
           lit_agreement = fraction of pixels where "Mitsuba non-black" equals Embree's
           prediction (hit, unoccluded, inside the projector frustum, front-facing to both);
           pattern_agreement = fraction of lit pixels where Mitsuba's frame/white ratio matches
           pattern[v_p, u_p]/255 at the Embree hit's projector pixel within 0.05 (and the same
           against a left-right mirrored pattern, which should be low: orientation check).
--crop WxH runs both peers on the centred WxH window of the camera (cropped_to); rates are per
ray / per camera pixel, and per_frame_s_full_est scales per_frame_s to the full camera.
Missing numpy / pillow / embreex / mitsuba are pip-installed (plain, then --user, then
--user --break-system-packages; or into --venv DIR, which is created and re-executed in). A peer
that fails gets its error in "errors" and the script exits 0. Exit 2: scene dir missing/malformed.
"""
import argparse, glob, importlib, json, math, os, platform, re, site, struct, subprocess, sys
import tempfile, time, zlib

T0 = time.perf_counter()
np = None


def die(msg):
    print(f"peers_synth.py: error: {msg}", file=sys.stderr)
    sys.exit(2)


def pip_install(pkg):
    errs = []
    for extra in ([], ["--user"], ["--user", "--break-system-packages"]):
        try:
            r = subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", *extra, pkg],
                               capture_output=True, text=True, timeout=1800)
            if r.returncode == 0:
                return errs
            errs.append((r.stderr or r.stdout).strip()[-400:])
        except Exception as e:  # noqa: BLE001 - pip missing, timeout, ...
            errs.append(repr(e))
    return errs


def ensure(mod, pkg):
    """Import mod, pip-installing pkg first if needed. Returns (module, error string)."""
    try:
        return importlib.import_module(mod), None
    except ImportError:
        pass
    errs = pip_install(pkg)
    importlib.invalidate_caches()
    if site.getusersitepackages() not in sys.path:  # a fresh --user site dir is not on the path yet
        sys.path.append(site.getusersitepackages())
    try:
        return importlib.import_module(mod), None
    except ImportError as e:
        return None, f"cannot import {mod} after pip install {pkg}: {e}; pip: {errs[:1]}"


def use_venv(d):
    """Create venv d if needed and re-exec this script inside it (installs happen there)."""
    py = os.path.join(d, "bin", "python")
    if os.path.realpath(sys.prefix) == os.path.realpath(d):
        return
    if not os.path.exists(py):
        subprocess.run([sys.executable, "-m", "venv", d], check=True)
    os.execv(py, [py, os.path.abspath(__file__), *sys.argv[1:]])


def pkg_version(name):
    try:
        from importlib.metadata import version
        return version(name)
    except Exception:  # noqa: BLE001
        return None


def cpu_model():
    try:
        return next(ln.split(":", 1)[1].strip() for ln in open("/proc/cpuinfo")
                    if ln.lower().startswith(("model name", "cpu model", "hardware")))
    except (OSError, StopIteration):
        return platform.processor() or platform.machine()


# ----------------------------------------------------------------------------- PNG / OBJ I/O
def write_png_gray(path, img):
    """Minimal 8-bit grayscale PNG writer (no Pillow needed for the test scene)."""
    h, w = img.shape
    raw = b"".join(b"\x00" + img[r].tobytes() for r in range(h))

    def chunk(t, data):
        return struct.pack(">I", len(data)) + t + data + struct.pack(">I", zlib.crc32(t + data))
    with open(path, "wb") as f:
        f.write(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 0, 0, 0, 0))
                + chunk(b"IDAT", zlib.compress(raw, 6)) + chunk(b"IEND", b""))


def read_png_gray(path, Image):
    im = Image.open(path)
    a = np.asarray(im)
    if a.ndim == 3:  # RGB(A) -> luminance
        a = 0.2126 * a[..., 0] + 0.7152 * a[..., 1] + 0.0722 * a[..., 2]
    scale = 65535.0 if a.dtype == np.uint16 or im.mode.startswith("I") else 255.0
    return a.astype(np.float32) / scale


def read_obj(path):
    """-> (V float64 (n,3), F int32 (m,3)) from v/f lines; polygons are fan-triangulated."""
    lines = open(path, "rb").read().split(b"\n")
    vl = [ln[2:] for ln in lines if ln.startswith(b"v ")]
    fl = [ln[2:] for ln in lines if ln.startswith(b"f ")]
    del lines
    try:
        V = np.array(b" ".join(vl).split(), dtype=np.float64).reshape(-1, 3)
        assert len(V) == len(vl)
    except (ValueError, AssertionError):  # some lines carry w or colours: keep xyz
        V = np.array([[float(t) for t in ln.split()[:3]] for ln in vl], dtype=np.float64)
    toks = b" ".join(fl).split()
    if len(toks) == 3 * len(fl):
        if b"/" in b"".join(toks[:3]):
            toks = [t.split(b"/")[0] for t in toks]
        F = np.array(toks, dtype=np.int64).reshape(-1, 3)
    else:
        tris = []
        for ln in fl:
            idx = [int(t.split(b"/")[0]) for t in ln.split()]
            tris += [(idx[0], idx[k], idx[k + 1]) for k in range(1, len(idx) - 1)]
        F = np.array(tris, dtype=np.int64).reshape(-1, 3)
    F = np.where(F < 0, F + len(V), F - 1)  # 1-based, negatives are relative
    if len(F) == 0 or F.min() < 0 or F.max() >= len(V):
        die(f"{path}: no faces or face index out of range")
    return V, F.astype(np.int32)


def write_ply(path, V, F):
    with open(path, "wb") as f:
        f.write((f"ply\nformat binary_little_endian 1.0\nelement vertex {len(V)}\n"
                 "property float x\nproperty float y\nproperty float z\n"
                 f"element face {len(F)}\nproperty list uchar int vertex_indices\nend_header\n").encode())
        f.write(np.ascontiguousarray(V, "<f4").tobytes())
        rec = np.empty(len(F), dtype=[("n", "u1"), ("i", "<i4", 3)])
        rec["n"], rec["i"] = 3, F
        f.write(rec.tobytes())


# ----------------------------------------------------------------------------- test scene
def icosphere(k):
    t = (1 + 5 ** 0.5) / 2
    V = np.array([[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t], [0, -1, -t],
                  [0, 1, -t], [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]], float)
    F = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4],
                  [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8],
                  [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]])
    V /= np.linalg.norm(V, axis=1, keepdims=True)
    for _ in range(k):
        e = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
        ue, inv = np.unique(e, axis=0, return_inverse=True)
        inv = inv.reshape(-1)
        mid = V[ue[:, 0]] + V[ue[:, 1]]
        mid /= np.linalg.norm(mid, axis=1, keepdims=True)
        m = len(F)
        a, b, c = (inv[:m] + len(V), inv[m:2 * m] + len(V), inv[2 * m:] + len(V))
        V = np.concatenate([V, mid])
        F = np.concatenate([np.stack([F[:, 0], a, c], 1), np.stack([F[:, 1], b, a], 1),
                            np.stack([F[:, 2], c, b], 1), np.stack([a, b, c], 1)])
    return V, F


def look_at_axes(origin, target, up=(0, 0, 1)):
    z = np.subtract(target, origin, dtype=float)
    z /= np.linalg.norm(z)
    x = np.cross(z, up)  # OpenCV: x right, y down, z forward -> x = z x up is "right"
    if np.linalg.norm(x) < 1e-9:
        x = np.array([1.0, 0, 0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return x, y, z


def make_test_scene(d, cam_wh, ntri, frames=30):
    os.makedirs(os.path.join(d, "patterns"), exist_ok=True)
    W, H = cam_wh
    fx = 2970.8 * W / 4096.0
    zc = 490.19
    # Plane covering 1.3x the camera footprint at z=0, sphere off-centre (asymmetric on purpose).
    hx, hy = 1.3 * zc * (W / 2) / fx, 1.3 * zc * (H / 2) / fx
    k = 1
    while 20 * 4 ** (k + 1) <= 0.7 * ntri and k < 9:
        k += 1
    SV, SF = icosphere(k)
    R = 80.0
    SV = SV * R + np.array([60.0, 40.0, 0.55 * R])
    n = max(1, int(round(math.sqrt(max(2, ntri - len(SF)) / 2))))
    gx, gy = np.meshgrid(np.linspace(-hx, hx, n + 1), np.linspace(-hy, hy, n + 1))
    PV = np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], 1)
    i = np.arange(n)[None, :] + (n + 1) * np.arange(n)[:, None]
    i = i.ravel()
    PF = np.concatenate([np.stack([i, i + 1, i + n + 2], 1), np.stack([i, i + n + 2, i + n + 1], 1)])
    V = np.concatenate([PV, SV])
    F = np.concatenate([PF, SF + len(PV)])
    with open(os.path.join(d, "mesh.obj"), "w") as f:
        f.write(f"# gcls peers_synth test scene: plane {len(PF)} + icosphere {len(SF)} triangles\n")
        f.write(("v %.5f %.5f %.5f\n" * len(V)) % tuple(V.ravel()))
        f.write(("f %d %d %d\n" * len(F)) % tuple((F + 1).ravel()))
    po = np.array([160.91, 0.0, zc])
    px, py, pz = look_at_axes(po, (0.0, 0.0, 0.0))
    Wp, Hp = 1920, 1080
    fxp = (Wp / 2) / math.tan(math.radians(36))
    rng = np.random.default_rng(1)
    pats = []
    uu = np.arange(Wp)[None, :] + 0.5
    for fi in range(frames):
        if fi == 0:
            img = np.full((Hp, Wp), 255, np.uint8)
        elif fi == 1:
            img = np.zeros((Hp, Wp), np.uint8)
        elif fi % 3 == 0:  # sinusoid, random period/phase
            per, ph = rng.uniform(8, 200), rng.uniform(0, 2 * math.pi)
            img = np.repeat((127.5 + 127.5 * np.sin(2 * math.pi * uu / per + ph)).astype(np.uint8), Hp, 0)
        else:  # binary stripes, random width, some horizontal
            per = int(rng.integers(4, 256))
            if fi % 5 == 0:
                col = ((np.arange(Hp)[:, None] // per) % 2 * 255).astype(np.uint8)
                img = np.repeat(col, Wp, 1)
            else:
                img = np.repeat(((np.arange(Wp)[None, :] // per) % 2 * 255).astype(np.uint8), Hp, 0)
        name = f"patterns/{fi:02d}.png"
        write_png_gray(os.path.join(d, name), np.ascontiguousarray(img))
        pats.append(name)
    rig = {"camera": {"width": W, "height": H, "fx": fx, "fy": fx, "cx": W / 2, "cy": H / 2,
                      "x": [1, 0, 0], "y": [0, -1, 0], "z": [0, 0, -1], "origin": [0, 0, zc]},
           "projector": {"width": Wp, "height": Hp, "fx": fxp, "fy": fxp, "cx": Wp / 2, "cy": Hp / 2,
                         "x": px.tolist(), "y": py.tolist(), "z": pz.tolist(), "origin": po.tolist()},
           "frames": frames, "patterns": pats, "spp": 1}
    json.dump(rig, open(os.path.join(d, "rig.json"), "w"), indent=2)
    print(f"wrote {d}: camera {W}x{H}, {len(F)} triangles (plane {len(PF)}, sphere {len(SF)}), "
          f"{frames} patterns {Wp}x{Hp}")


# ----------------------------------------------------------------------------- rig / rays
class Lens:
    def __init__(self, j):
        self.W, self.H = int(j["width"]), int(j["height"])
        self.fx, self.fy, self.cx, self.cy = (float(j[k]) for k in ("fx", "fy", "cx", "cy"))
        self.R = np.stack([np.asarray(j[a], float) for a in ("x", "y", "z")], 1)  # cols = axes
        self.o = np.asarray(j["origin"], float)

    def scaled(self, s):
        c = Lens.__new__(Lens)
        c.__dict__.update(self.__dict__)
        c.W, c.H = max(1, int(round(self.W * s))), max(1, int(round(self.H * s)))
        sx, sy = c.W / self.W, c.H / self.H  # keep cx/W and cy/H (a centred rig stays centred)
        c.fx, c.fy, c.cx, c.cy = self.fx * sx, self.fy * sx, self.cx * sx, self.cy * sy
        return c

    def dirs(self, x0, y0, w, h):
        """World directions (float32, (h*w,3), unnormalised) of pixel centres in the window."""
        u = (np.arange(x0, x0 + w, dtype=np.float64) + 0.5 - self.cx) / self.fx
        v = (np.arange(y0, y0 + h, dtype=np.float64) + 0.5 - self.cy) / self.fy
        d = (u[None, :, None] * self.R[:, 0] + v[:, None, None] * self.R[:, 1] + self.R[:, 2])
        return d.reshape(-1, 3).astype(np.float32)

    def project(self, p):
        q = (p - self.o) @ self.R  # world -> lens
        z = q[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            return self.fx * q[:, 0] / z + self.cx, self.fy * q[:, 1] / z + self.cy, z

    def mitsuba_to_world(self):
        """Mitsuba sensors/projectors look along local +Z with +Y up and image x towards local -X:
        local (X, Y, Z) = (-x_cv, -y_cv, z_cv)."""
        M = np.eye(4)
        M[:3, 0], M[:3, 1], M[:3, 2], M[:3, 3] = -self.R[:, 0], -self.R[:, 1], self.R[:, 2], self.o
        return M

    def fov_x_deg(self):
        return math.degrees(2 * math.atan(self.W / (2 * self.fx)))


# ----------------------------------------------------------------------------- Embree
_MP = {}


def _mp_run(args):
    """-> (result, CPU seconds this process spent casting the span)."""
    kind, lo, hi = args
    g = _MP
    c = time.process_time()
    if kind == "primary":
        r = g["scene"].run(g["o"][lo:hi], g["d"][lo:hi], query="DISTANCE")
    else:
        r = g["scene"].run(g["so"][lo:hi], g["sd"][lo:hi], g["sdist"][lo:hi], query="OCCLUDED")
    return r, time.process_time() - c


def cast(scene, kind, arrays, nproc, chunk=1 << 20):
    """Cast rays in chunks; nproc > 1 uses forked workers (run() holds the GIL)."""
    n = len(arrays[0])
    spans = [(kind, lo, min(n, lo + chunk)) for lo in range(0, n, chunk)]
    _MP.clear()
    _MP["scene"] = scene
    if kind == "primary":
        _MP["o"], _MP["d"] = arrays
    else:
        _MP["so"], _MP["sd"], _MP["sdist"] = arrays
    if nproc <= 1:
        t = time.perf_counter()
        res = [_mp_run(s) for s in spans]
        dt = time.perf_counter() - t
    else:
        import multiprocessing as mp
        spans = [(kind, lo, min(n, lo + max(1, -(-n // (4 * nproc)))))
                 for lo in range(0, n, max(1, -(-n // (4 * nproc))))]
        ctx = mp.get_context("fork")
        with ctx.Pool(nproc) as pool:
            pool.map(int, range(nproc))  # workers started before the clock
            t = time.perf_counter()
            res = pool.map(_mp_run, spans, chunksize=1)
            dt = time.perf_counter() - t
    cpu = sum(c for _, c in res)
    res = [r for r, _ in res]
    return (np.concatenate(res) if res else np.zeros(0)), dt, cpu


def shadow_rays(hitp, proj_o):
    sd = (proj_o[None, :] - hitp).astype(np.float32)
    L = np.linalg.norm(sd, axis=1, keepdims=True)
    so = (hitp + 0.01 * sd / L).astype(np.float32)
    dist = (1.0 - 0.02 / L[:, 0]).astype(np.float32)  # stop just short of the projector
    return so, sd, dist


def bench_embree(V, F, cam, proj, win, out):
    from embreex import rtcore_scene as rtcs
    from embreex.mesh_construction import TriangleMesh
    libs = glob.glob(os.path.join(os.path.dirname(os.path.dirname(rtcs.__file__)), "embreex.libs", "libembree*"))
    res = {"version": f"embreex {pkg_version('embreex')}" +
           (f" ({os.path.basename(libs[0])})" if libs else "")}
    x0, y0, w, h = win
    Vf, Fi = np.ascontiguousarray(V, np.float32), np.ascontiguousarray(F, np.int32)
    t = time.perf_counter()
    scene = rtcs.EmbreeScene()
    TriangleMesh(scene, Vf, Fi)
    scene.run(np.zeros((1, 3), np.float32), np.ones((1, 3), np.float32), query="DISTANCE")  # commit
    res["build_s"] = time.perf_counter() - t
    d = cam.dirs(x0, y0, w, h)
    o = np.broadcast_to(cam.o.astype(np.float32), d.shape).copy()
    modes = {}
    nprocs = [1] + ([os.cpu_count()] if (os.cpu_count() or 1) > 1 else [])
    for npr in nprocs:
        try:
            tfar, tp, cp = cast(scene, "primary", (o, d), npr)
            hit = tfar < 1e30
            hitp = o[hit].astype(np.float64) + tfar[hit, None].astype(np.float64) * d[hit]
            so, sd, sdist = shadow_rays(hitp, proj.o)
            occ, ts, cs = cast(scene, "shadow", (so, sd, sdist), npr)
            modes[npr] = {"primary_s": tp, "shadow_s": ts, "rays": int(len(d) + len(so)),
                          "mrays_per_s": (len(d) + len(so)) / (tp + ts) / 1e6,
                          "cpu_s": cp + cs,
                          "mrays_per_cpu_s": (len(d) + len(so)) / max(cp + cs, 1e-9) / 1e6}
        except Exception as e:  # noqa: BLE001
            modes[npr] = {"error": repr(e)}
    ok = {k: v for k, v in modes.items() if "error" not in v}
    if not ok:
        raise RuntimeError(f"embree casting failed: {modes}")
    best = max(ok, key=lambda k: ok[k]["mrays_per_s"])
    res.update({"primary_s": ok[best]["primary_s"], "shadow_s": ok[best]["shadow_s"],
                "mrays_per_s": ok[best]["mrays_per_s"], "hit_fraction": float(hit.mean()),
                "threads": best,
                "mode": "in-process, 1 thread" if best == 1 else f"{best} forked worker processes",
                "primary_rays": int(len(d)), "shadow_rays": int(len(so)),
                "unoccluded_fraction_of_hits": float((occ < 0).mean()) if len(occ) else None,
                "by_threads": {str(k): v for k, v in modes.items()},
                "cropped_to": [w, h] if (w, h) != (cam.W, cam.H) else None,
                "note": "build uses TBB (all cores); EmbreeScene.run() is a serial rtcIntersect1/"
                        "rtcOccluded1 loop that holds the GIL, so parallel casting needs processes"})
    out["embree"] = res
    return scene


def embree_predict(scene, V, F, cam, proj):
    """Per pixel of cam (full): lit prediction and projector pixel of the hit."""
    d = cam.dirs(0, 0, cam.W, cam.H)
    o = np.broadcast_to(cam.o.astype(np.float32), d.shape).copy()
    r = scene.run(o, d, output=1)
    hit = r["geomID"] >= 0
    t = r["tfar"]
    p = o[hit].astype(np.float64) + t[hit, None].astype(np.float64) * d[hit]
    tri = F[r["primID"][hit]]
    n = np.cross(V[tri[:, 1]] - V[tri[:, 0]], V[tri[:, 2]] - V[tri[:, 0]])  # CCW front face
    so, sd, sdist = shadow_rays(p, proj.o)
    unocc = scene.run(so, sd, sdist, query="OCCLUDED") < 0
    up, vp, zp = proj.project(p)
    inside = (zp > 0) & (up >= 0) & (up < proj.W) & (vp >= 0) & (vp < proj.H)
    front = (np.einsum("ij,ij->i", n, proj.o - p) > 0) & (np.einsum("ij,ij->i", n, cam.o - p) > 0)
    lit = np.zeros(len(d), bool)
    lit[hit] = unocc & inside & front
    U = np.full(len(d), -1, np.int64)
    Vv = np.full(len(d), -1, np.int64)
    U[hit] = np.where(inside, np.floor(np.nan_to_num(up)), -1)
    Vv[hit] = np.where(inside, np.floor(np.nan_to_num(vp)), -1)
    return hit.reshape(cam.H, cam.W), lit.reshape(cam.H, cam.W), U.reshape(cam.H, cam.W), Vv.reshape(cam.H, cam.W)


# ----------------------------------------------------------------------------- Mitsuba
def llvm_candidates():
    c = [os.environ["DRJIT_LIBLLVM_PATH"]] if os.environ.get("DRJIT_LIBLLVM_PATH") else []
    found = glob.glob("/usr/lib/x86_64-linux-gnu/libLLVM*.so*") + glob.glob("/usr/lib/llvm-*/lib/libLLVM*.so*") \
        + glob.glob("/usr/lib64/libLLVM*.so*") + glob.glob("/usr/local/lib/libLLVM*.so*")

    def ver(p):
        m = re.search(r"(\d+)", os.path.basename(p).replace("libLLVM", ""))
        return int(m.group(1)) if m else 0
    seen = set(os.path.realpath(x) for x in c)
    for p in sorted(found, key=ver, reverse=True):
        if os.path.realpath(p) not in seen:
            seen.add(os.path.realpath(p))
            c.append(p)
    return [None] + c  # None: let Dr.Jit search by itself first


def llvm_probe_render():
    """The probe, run in a subprocess (`--llvm-probe`): the benchmark's kind of scene (PLY mesh
    with face normals, diffuse BSDF, projector emitter with a nearest-filtered raw bitmap,
    luminance film, box filter, independent and stratified samplers: build_mitsuba_scene) on a
    tiny rig, both sensors rendered. Prints 'ok' if some pixel is lit and all are finite."""
    import mitsuba as mi
    mi.set_variant("llvm_ad_rgb")
    d = tempfile.mkdtemp(prefix="peers_synth_probe_")
    ply = os.path.join(d, "mesh.ply")
    V = np.array([[-200.0, -200.0, 0.0], [200.0, -200.0, 0.0], [200.0, 200.0, 0.0], [-200.0, 200.0, 0.0]])
    write_ply(ply, V, np.array([[0, 1, 2], [0, 2, 3]], np.int32))
    cam = Lens({"width": 8, "height": 6, "fx": 10.0, "fy": 10.0, "cx": 4.0, "cy": 3.0,
                "x": [1, 0, 0], "y": [0, -1, 0], "z": [0, 0, -1], "origin": [0, 0, 490.0]})
    px, py, pz = look_at_axes(np.array([160.0, 0.0, 490.0]), (0.0, 0.0, 0.0))
    proj = Lens({"width": 16, "height": 9, "fx": 12.0, "fy": 12.0, "cx": 8.0, "cy": 4.5,
                 "x": px.tolist(), "y": py.tolist(), "z": pz.tolist(), "origin": [160.0, 0.0, 490.0]})
    pat = np.ones((proj.H, proj.W), np.float32)
    scene = build_mitsuba_scene(mi, ply, cam, proj, (0, 0, cam.W, cam.H), 1, pat, cam.scaled(1.0))
    imgs = [np.array(mi.render(scene, spp=1, seed=0, sensor=k)) for k in (0, 1)]
    os.remove(ply)
    os.rmdir(d)
    assert all(np.isfinite(im).all() for im in imgs), "non-finite pixels"
    assert all(float(im.max()) > 0 for im in imgs), "no lit pixel"
    print("ok")


def llvm_version(path):
    m = re.search(r"libLLVM-?(\d+)", os.path.basename(path or ""))
    return int(m.group(1)) if m else None


def probe_llvm(notes, allow_apt):
    """Find a libLLVM that Dr.Jit can use, in subprocesses (a bad one aborts). -> path/None/False.

    Each probe renders the benchmark's kind of scene with a fresh Dr.Jit kernel cache (a temp
    HOME): kernels cached by an earlier run with another libLLVM would otherwise let a broken
    one pass the probe and then die in instruction selection on the scene's first new kernel.
    drjit 1.5 needs LLVM >= 16 in practice (LLVM 15 cannot select `fminimum`), so as root with
    no such libLLVM on the machine, Debian's libllvm19 is installed before probing."""
    def apt_install():
        for pkg in ("libllvm19", "libllvm18", "libllvm17", "libllvm16"):
            r = subprocess.run(["bash", "-c", "(apt-get install -y -qq %s || (apt-get update -qq && "
                                "apt-get install -y -qq %s))" % (pkg, pkg)],
                               env=dict(os.environ, DEBIAN_FRONTEND="noninteractive"),
                               capture_output=True, text=True, timeout=900)
            notes.append(f"apt-get install {pkg}: rc {r.returncode}")
            if r.returncode == 0:
                return True
        return False

    may_apt = allow_apt and hasattr(os, "geteuid") and os.geteuid() == 0
    installed = False
    if may_apt and not any((llvm_version(c) or 0) >= 16 for c in llvm_candidates() if c):
        installed = apt_install()

    def try_all():
        for cand in llvm_candidates():
            env = dict(os.environ)
            if cand:
                env["DRJIT_LIBLLVM_PATH"] = cand
            else:
                env.pop("DRJIT_LIBLLVM_PATH", None)
            home = tempfile.mkdtemp(prefix="peers_synth_home_")
            env["HOME"] = home
            try:
                r = subprocess.run([sys.executable, os.path.abspath(__file__), "--llvm-probe"],
                                   env=env, capture_output=True, text=True, timeout=300)
                if r.returncode == 0 and "ok" in r.stdout:
                    return cand if cand else ""
                tail = [ln for ln in (r.stderr + r.stdout).splitlines() if ln.strip() and
                        not ln.strip().startswith("0x")]
                notes.append(f"llvm probe {cand or '(drjit default search)'}: rc {r.returncode}: "
                             f"{' | '.join(tail[-2:])[:200]}")
            except Exception as e:  # noqa: BLE001
                notes.append(f"llvm probe {cand}: {e!r}")
            finally:
                subprocess.run(["rm", "-rf", home])
        return False
    got = try_all()
    if got is False and may_apt and not installed and apt_install():
        got = try_all()
    return got


def build_mitsuba_scene(mi, ply, cam, proj, win, spp, pat0, val_cam):
    x0, y0, w, h = win
    film = {"type": "hdrfilm", "width": cam.W, "height": cam.H, "pixel_format": "luminance",
            "rfilter": {"type": "box"}}
    if (w, h) != (cam.W, cam.H):
        film.update({"crop_offset_x": x0, "crop_offset_y": y0, "crop_width": w, "crop_height": h})

    def sensor(lens, film, sampler):
        s = {"type": "perspective", "fov": lens.fov_x_deg(), "fov_axis": "x",
             "to_world": mi.ScalarTransform4f(lens.mitsuba_to_world().tolist()),
             "near_clip": 1.0, "far_clip": 1e5, "film": film, "sampler": sampler}
        ppx, ppy = (lens.W / 2 - lens.cx) / lens.W, (lens.H / 2 - lens.cy) / lens.H
        if abs(ppx) > 1e-9 or abs(ppy) > 1e-9:  # sign verified: ray of pixel u = (u - cx)/fx
            s["principal_point_offset_x"], s["principal_point_offset_y"] = ppx, ppy
        return s
    d = {"type": "scene",
         "integrator": {"type": "path", "max_depth": 2},
         "cam": sensor(cam, film, {"type": "independent", "sample_count": spp}),
         "val": sensor(val_cam, {"type": "hdrfilm", "width": val_cam.W, "height": val_cam.H,
                                 "pixel_format": "luminance", "rfilter": {"type": "box"}},
                       {"type": "stratified", "sample_count": 1, "jitter": False}),
         "mesh": {"type": "ply", "filename": ply, "face_normals": True,
                  "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.8, 0.8, 0.8]}}},
         "projector": {"type": "projector", "fov": proj.fov_x_deg(), "fov_axis": "x",
                       "to_world": mi.ScalarTransform4f(proj.mitsuba_to_world().tolist()),
                       "irradiance": {"type": "bitmap", "raw": True, "filter_type": "nearest",
                                      "wrap_mode": "clamp",
                                      "bitmap": mi.Bitmap(pat0[..., None].astype(np.float32))}}}
    return mi.load_dict(d)


def bench_mitsuba(a, V, F, cam, proj, win, rig, pats, Image, notes, out, embree_scene):
    mres = {"version": None, "variant": None, "first_frame_s": None, "per_frame_s": None,
            "frames_rendered": 0, "spp": int(rig.get("spp", 1)),
            "cropped_to": [win[2], win[3]] if (win[2], win[3]) != (cam.W, cam.H) else None}
    out["mitsuba"] = mres
    llvm = probe_llvm(notes, not a.no_apt)
    variant = "llvm_ad_rgb"
    if llvm is False:
        variant = "scalar_rgb"
        out["errors"]["mitsuba_variant"] = "llvm_ad_rgb unusable (no working libLLVM, see " \
                                           "errors.mitsuba_llvm_probe); fell back to scalar_rgb"
    elif llvm:
        os.environ["DRJIT_LIBLLVM_PATH"] = llvm
    mres["llvm_lib"] = llvm if llvm is not False else None
    import mitsuba as mi
    import drjit as dr
    mi.set_variant(variant)
    mres.update({"version": f"mitsuba {mi.__version__}, drjit {dr.__version__}", "variant": variant})
    if hasattr(dr, "thread_count"):
        mres["threads"] = dr.thread_count()
    tmpd = tempfile.mkdtemp(prefix="peers_synth_")
    ply = os.path.join(tmpd, "mesh.ply")
    write_ply(ply, V, F)
    sval = min(1.0, 320.0 / cam.W)
    val_cam = cam.scaled(sval)
    t = time.perf_counter()
    scene = build_mitsuba_scene(mi, ply, cam, proj, win, mres["spp"], pats(0), val_cam)
    mres["load_s"] = time.perf_counter() - t  # PLY read + Embree/BVH build inside Mitsuba
    os.remove(ply)
    os.rmdir(tmpd)
    params = mi.traverse(scene)
    key = next(k for k in params.keys() if k.endswith("irradiance.data"))
    nframes = a.frames if a.frames is not None else int(rig.get("frames", len(rig["patterns"])))
    times = []
    for fi in range(nframes):
        el = time.perf_counter() - T0
        if times and el + (times[-1] if len(times) > 1 else 0) > a.budget_s:
            notes.append(f"mitsuba: budget {a.budget_s}s reached after {len(times)} of {nframes} frames")
            break
        pat = pats(fi % len(rig["patterns"]))[..., None]
        t = time.perf_counter()
        params[key] = mi.TensorXf(pat)
        params.update()
        img = np.array(mi.render(scene, spp=mres["spp"], seed=fi, sensor=0))
        times.append(time.perf_counter() - t)
        mres["frames_rendered"] = len(times)
        mres["first_frame_s"] = times[0]
        if len(times) > 1:
            mres["per_frame_s"] = float(np.mean(times[1:]))
    if len(times) > 1:
        px = win[2] * win[3]
        mres["mpix_per_s"] = px / mres["per_frame_s"] / 1e6
        mres["per_frame_s_full_est"] = mres["per_frame_s"] * cam.W * cam.H / px
        mres["per_frame_s_min"] = float(np.min(times[1:]))
    mres["frame_s"] = times
    mres["mean_of_last_frame"] = float(img.mean())
    # --- validation on the low-res camera (cheap): Embree prediction vs Mitsuba.
    if embree_scene is None:
        out["validation"] = {"error": "embree did not run"}
        return
    try:
        hit, lit, U, Vp = embree_predict(embree_scene, V, F, val_cam, proj)
        white = np.ones((proj.H, proj.W), np.float32)
        params[key] = mi.TensorXf(white[..., None])
        params.update()
        rw = np.array(mi.render(scene, spp=1, seed=0, sensor=1))[..., 0]
        # Synthetic check pattern, asymmetric in both projector axes (levels 0, 0.1, ..., 1).
        gu, gv = np.meshgrid(np.arange(proj.W), np.arange(proj.H))
        p0 = (((gu // 64) * 7 + (gv // 48) * 3) % 11 / 10.0).astype(np.float32)
        params[key] = mi.TensorXf(p0[..., None])
        params.update()
        rp = np.array(mi.render(scene, spp=1, seed=0, sensor=1))[..., 0]
        mlit = rw > 1e-6 * max(1e-30, float(rw.max()))
        both = lit & mlit
        ratio = np.where(both, rp / np.where(rw > 0, rw, 1), 0)
        nb = int(both.sum())

        def agree(uu, vv):
            pred = p0[np.clip(vv, 0, proj.H - 1), np.clip(uu, 0, proj.W - 1)]
            return float((np.abs(ratio - pred)[both] < 0.05).mean()) if nb else None
        out["validation"] = {
            "camera": [val_cam.W, val_cam.H],
            "embree_hit_fraction": float(hit.mean()), "embree_lit_fraction": float(lit.mean()),
            "mitsuba_lit_fraction": float(mlit.mean()),
            "lit_agreement": float((lit == mlit).mean()),
            "pattern_agreement": agree(U, Vp),
            "pattern_agreement_mirrored_x": agree(proj.W - 1 - U, Vp),
            "pattern_agreement_mirrored_y": agree(U, proj.H - 1 - Vp),
            "note": "Mitsuba (stratified, no jitter = pixel centres) vs Embree on a "
                    f"{val_cam.W}x{val_cam.H} copy of the camera; pattern = synthetic 2-D check "
                    "(64x48 px cells, 11 levels); mirrored values should be low"}
    except Exception as e:  # noqa: BLE001
        out["validation"] = {"error": repr(e)}


# ----------------------------------------------------------------------------- main
def parse_wh(s):
    m = re.fullmatch(r"(\d+)[xX](\d+)", s or "")
    if not m:
        raise argparse.ArgumentTypeError(f"expected WxH, got {s!r}")
    return int(m.group(1)), int(m.group(2))


def main():
    global np
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scene-dir")
    ap.add_argument("--out")
    ap.add_argument("--budget-s", type=float, default=300.0,
                    help="wall-clock budget from start; no further Mitsuba frames past it")
    ap.add_argument("--frames", type=int, help="override rig.json frames")
    ap.add_argument("--crop", type=parse_wh, help="run on the centred WxH window of the camera")
    ap.add_argument("--make-test-scene", metavar="DIR")
    ap.add_argument("--camera", type=parse_wh, default=(1024, 750))
    ap.add_argument("--triangles", type=int, default=2000)
    ap.add_argument("--venv", help="create/use this venv for the installs (re-executes in it)")
    ap.add_argument("--no-apt", action="store_true", help="never apt-get install libllvm")
    ap.add_argument("--llvm-probe", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.venv:
        use_venv(a.venv)
    np, err = ensure("numpy", "numpy")
    if np is None:
        die(err)
    if a.llvm_probe:
        llvm_probe_render()
        return 0
    if a.make_test_scene:
        make_test_scene(a.make_test_scene, a.camera, a.triangles)
        return 0
    if not a.scene_dir or not a.out:
        ap.error("--scene-dir and --out are required (or --make-test-scene DIR)")
    rp = os.path.join(a.scene_dir, "rig.json")
    if not os.path.isfile(rp) or not os.path.isfile(os.path.join(a.scene_dir, "mesh.obj")):
        die(f"{a.scene_dir}: rig.json or mesh.obj missing")
    try:
        rig = json.load(open(rp))
        cam, proj = Lens(rig["camera"]), Lens(rig["projector"])
        assert rig["patterns"], "no patterns"
        for p in rig["patterns"]:
            assert os.path.isfile(os.path.join(a.scene_dir, p)), f"missing {p}"
    except (AssertionError, KeyError, TypeError, ValueError) as e:
        die(f"malformed {rp}: {e!r}")
    out = {"embree": {}, "mitsuba": {},
           "machine": {"cpu": cpu_model(), "cores": os.cpu_count(), "python": platform.python_version(),
                       "numpy": np.__version__},
           "errors": {}}
    notes = []
    t = time.perf_counter()
    V, F = read_obj(os.path.join(a.scene_dir, "mesh.obj"))
    out["scene"] = {"dir": os.path.abspath(a.scene_dir), "camera": [cam.W, cam.H],
                    "projector": [proj.W, proj.H], "triangles": int(len(F)), "vertices": int(len(V)),
                    "obj_read_s": time.perf_counter() - t}
    if abs(cam.fx - cam.fy) > 1e-6 * cam.fx or abs(proj.fx - proj.fy) > 1e-6 * proj.fx:
        notes.append("fx != fy: Mitsuba's pinholes have square pixels (fov from fx); Embree uses both")
    if abs(proj.cx - proj.W / 2) > 1e-6 or abs(proj.cy - proj.H / 2) > 1e-6:
        notes.append("projector principal point is off-centre: Mitsuba's projector emitter has no "
                     "principal point offset, so its pattern lands shifted (see validation)")
    if a.crop:
        w, h = min(a.crop[0], cam.W), min(a.crop[1], cam.H)
    else:
        w, h = cam.W, cam.H
    win = ((cam.W - w) // 2, (cam.H - h) // 2, w, h)
    Image, perr = ensure("PIL.Image", "pillow")
    cache = {}

    def pats(i):
        if i not in cache:
            if Image is None:
                raise RuntimeError(perr)
            p = read_png_gray(os.path.join(a.scene_dir, rig["patterns"][i]), Image)
            if p.shape != (proj.H, proj.W):
                raise RuntimeError(f"pattern {i} is {p.shape}, projector {proj.W}x{proj.H}")
            cache.clear() if len(cache) > 4 else None
            cache[i] = p
        return cache[i]
    escene = None
    emb, err = ensure("embreex", "embreex")
    if emb is None:
        out["errors"]["embree"] = err
    else:
        try:
            escene = bench_embree(V, F, cam, proj, win, out)
        except Exception as e:  # noqa: BLE001
            out["errors"]["embree"] = repr(e)
    mit, err = ensure("mitsuba", "mitsuba")
    if mit is None:
        out["errors"]["mitsuba"] = err
    else:
        try:
            bench_mitsuba(a, V, F, cam, proj, win, rig, pats, Image, notes, out, escene)
        except Exception as e:  # noqa: BLE001
            out["errors"]["mitsuba"] = repr(e)
    probe = [n for n in notes if n.startswith(("llvm probe", "apt-get"))]
    if probe:
        out["errors"]["mitsuba_llvm_probe"] = probe
    out["notes"] = [n for n in notes if n not in probe]
    out["total_s"] = time.perf_counter() - T0
    with open(a.out, "w") as f:
        json.dump(out, f, indent=2)

    e, m, v = out["embree"], out["mitsuba"], out.get("validation", {})
    print(f"scene {cam.W}x{cam.H} cam, {len(F)} triangles" + (f", crop {w}x{h}" if (w, h) != (cam.W, cam.H) else "")
          + f"; {out['machine']['cpu']}, {os.cpu_count()} cores")
    if "embree" in out["errors"]:
        print(f"embree   ERROR {out['errors']['embree'][:150]}")
    elif e:
        print(f"embree   build {e['build_s']:.3f}s primary {e['primary_s']:.3f}s shadow {e['shadow_s']:.3f}s "
              f"{e['mrays_per_s']:.2f} Mrays/s ({e['mode']}), hits {100 * e['hit_fraction']:.1f}%")
    if "mitsuba" in out["errors"]:
        print(f"mitsuba  ERROR {out['errors']['mitsuba'][:150]}")
    if m.get("first_frame_s") is not None:
        pf = m.get("per_frame_s")
        print(f"mitsuba  {m['variant']}: load {m.get('load_s', 0):.2f}s first frame {m['first_frame_s']:.2f}s, "
              f"per frame {pf if pf is None else round(pf, 3)}s over {m['frames_rendered']} frames, spp {m['spp']}")
    if v:
        print("validation " + ("ERROR " + v["error"] if "error" in v else
              f"lit agreement {v['lit_agreement']:.4f}, pattern agreement {v['pattern_agreement']:.4f} "
              f"(mirrored x {v['pattern_agreement_mirrored_x']:.3f}, y {v['pattern_agreement_mirrored_y']:.3f})"))
    for n in out["notes"]:
        print("note:", n)
    return 0


if __name__ == "__main__":
    sys.exit(main())
