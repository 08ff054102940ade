"""Overhead of gcls.decode on in-memory frames against the library's own in-memory decode
(`gcls::decode::decode` on a `Stack` built beforehand, timed inside the extension) of the same
frames: python python/bench/decode_overhead.py [--camera 1280x960] [--repeats 7] [--device cpu,gpu]

Prints, per device, the best and median wall-clock seconds of both and their ratios, and the
median process CPU time per call (getrusage, all threads). The frames are a synthesized scan of the gauge block under the
paper's rig (26 frames, 8-bit).
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import time

import gcls
from gcls import _gcls


def cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--camera", default="1280x960")
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--device", default="cpu,gpu")
    args = ap.parse_args()
    w, h = map(int, args.camera.split("x"))
    scene = {
        "seed": 7,
        "supersampling": 1,
        "rig": {"preset": "paper", "camera": {"width": w, "height": h, "focal_px": [490.19 / 0.165 * w / 1280] * 2}},
        "mesh": [{"part": "plane", "size_mm": [400.0, 300.0], "albedo": 0.5}, {"part": "gauge", "albedo": 0.8}],
    }
    s = gcls.synth(scene, device="cpu")
    manifest = json.dumps(s.manifest)
    print(f"frames {s.frames.shape} {s.frames.dtype}, {s.frames.nbytes / 2**20:.1f} MiB")
    for device in args.device.split(","):
        name = gcls.device_name(device)
        gcls.decode(s.frames, s.manifest, device=device)  # warm-up: pipelines, pools
        _gcls._time_library_decode(s.frames, manifest, device, 1)
        lib, py, lib_cpu, py_cpu = [], [], [], []
        for _ in range(args.repeats):
            # Interleaved, so that load from other processes hits both alike. The process CPU
            # time of each call (all its threads: rayon's, lavapipe's) is steadier than the
            # wall clock on a shared machine; the library's Stack copy is taken out of it.
            c = cpu_s()
            _gcls._time_library_decode(s.frames, manifest, device, 0)  # the Stack copy alone
            copy = cpu_s() - c
            c = cpu_s()
            lib += _gcls._time_library_decode(s.frames, manifest, device, 1)
            lib_cpu.append(cpu_s() - c - copy)
            c = cpu_s()
            t = time.perf_counter()
            gcls.decode(s.frames, s.manifest, device=device)
            py.append(time.perf_counter() - t)
            py_cpu.append(cpu_s() - c)
        med = statistics.median
        print(
            f"{device} ({name}): wall: library best {min(lib):.4f} s median {med(lib):.4f} s, "
            f"gcls.decode best {min(py):.4f} s median {med(py):.4f} s, ratio of bests "
            f"{min(py) / min(lib):.3f}, of medians {med(py) / med(lib):.3f} | process CPU per call: "
            f"library median {med(lib_cpu):.3f} s, gcls.decode median {med(py_cpu):.3f} s, ratio "
            f"{med(py_cpu) / med(lib_cpu):.3f}"
        )


if __name__ == "__main__":
    main()
