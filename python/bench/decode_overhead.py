"""Overhead of gcls.decode on in-memory frames against the library's own in-memory decode
(`gcls::decode::decode` on a `Stack` built beforehand, timed inside the extension) of the same
frames: python python/bench/decode_overhead.py [--camera 1280x960] [--repeats 7] [--device cpu,gpu]

Prints, per device, the best and median seconds of both and the ratio of the bests, plus the
process CPU time (getrusage). The frames are a synthesized scan of the gauge block under the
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
        lib, py = [], []
        r0 = resource.getrusage(resource.RUSAGE_SELF)
        for _ in range(args.repeats):
            # Interleaved, so that load from other processes hits both alike.
            lib += _gcls._time_library_decode(s.frames, manifest, device, 1)
            t = time.perf_counter()
            gcls.decode(s.frames, s.manifest, device=device)
            py.append(time.perf_counter() - t)
        r1 = resource.getrusage(resource.RUSAGE_SELF)
        cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
        print(
            f"{device} ({name}): library best {min(lib):.4f} s median {statistics.median(lib):.4f} s | "
            f"gcls.decode best {min(py):.4f} s median {statistics.median(py):.4f} s | "
            f"ratio of bests {min(py) / min(lib):.3f}, of medians {statistics.median(py) / statistics.median(lib):.3f} | "
            f"process CPU {cpu:.2f} s for {args.repeats} x 2 decodes"
        )


if __name__ == "__main__":
    main()
