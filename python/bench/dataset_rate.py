"""Scans per second of gcls.batch.synth_dataset: a plain serial loop (no Ray), then a local Ray
with 1 and with 2 worker CPUs (one task per scan):
python python/bench/dataset_rate.py [--n 8] [--camera 320x240] [--device cpu]

Each run writes a fresh dataset under a temporary directory; Ray's start-up is timed apart
from the batch. Prints wall-clock seconds, scans/s and the process CPU time of the driver
(the workers are other processes: their CPU time is not in it).
"""

from __future__ import annotations

import argparse
import resource
import tempfile
import time
from pathlib import Path

from gcls import batch


def spec(w: int, h: int, device: str) -> dict:
    return {
        "seed": 5,
        "device": device,
        "scene": {
            "supersampling": 1,
            "rig": {"preset": "paper", "camera": {"width": w, "height": h, "focal_px": [2970.85 * w / 1280] * 2}},
            "mesh": [{"part": "plane", "size_mm": [400.0, 300.0], "albedo": 0.5}],
        },
        "draw": {
            "parts": ["gauge", "stepped", "sphere"],
            "translate_mm": [[-10, 10], [-10, 10], [0, 5]],
            "rotate_deg": [[0, 0], [0, 0], [-20, 20]],
            "albedo": [0.5, 0.9],
            "read_noise_e": [4, 12],
        },
    }


def cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=8)
    ap.add_argument("--camera", default="320x240")
    ap.add_argument("--device", default="cpu")
    args = ap.parse_args()
    w, h = map(int, args.camera.split("x"))
    s = spec(w, h, args.device)
    with tempfile.TemporaryDirectory() as tmp:
        c = cpu_s()
        r = batch.synth_dataset(s, args.n, Path(tmp) / "serial", serial=True, progress=False)
        print(f"serial loop: {args.n} scans of {w}x{h} in {r.seconds:.2f} s = {r.per_second:.2f} scans/s (driver CPU {cpu_s() - c:.2f} s)")
        import ray

        for cpus in (1, 2):
            t = time.perf_counter()
            ray.init(num_cpus=cpus, include_dashboard=False, log_to_driver=False)
            start = time.perf_counter() - t
            c = cpu_s()
            r = batch.synth_dataset(s, args.n, Path(tmp) / f"ray{cpus}", progress=False)
            print(
                f"ray, {cpus} worker(s): {args.n} scans in {r.seconds:.2f} s = {r.per_second:.2f} scans/s "
                f"(ray.init {start:.1f} s apart; driver CPU {cpu_s() - c:.2f} s)"
            )
            ray.shutdown()


if __name__ == "__main__":
    main()
