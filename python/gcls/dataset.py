"""``gcls-dataset SPEC.toml -o DIR [-n N] [--ray ADDRESS]`` (also ``python -m gcls dataset``):
synthesizes a randomized dataset of scans with exact truth, on Ray or serially."""

from __future__ import annotations

import argparse
import sys
from typing import List, Optional


def main(argv: Optional[List[str]] = None) -> int:
    """Runs the command; returns the exit status (0 done, 1 failed, 2 bad usage)."""
    p = argparse.ArgumentParser(
        prog="gcls-dataset",
        description="Synthesize N randomized GCLS scans (frames, stack.json, truth/, scan.json) "
        "from a spec, one Ray task per scan; scans that exist are skipped.",
    )
    p.add_argument("spec", help="the dataset spec (TOML; see gcls.batch)")
    p.add_argument("-o", "--out", required=True, help="dataset directory")
    p.add_argument("-n", "--count", type=int, default=None, help="number of scans (default: the spec's count)")
    p.add_argument("--ray", metavar="ADDRESS", default=None, help="Ray cluster address (auto, ray://host:10001); default: a local Ray")
    p.add_argument("--serial", action="store_true", help="no Ray: one scan after the other in this process")
    p.add_argument("--device", choices=["auto", "gpu", "cpu"], default=None, help="override the spec's device")
    p.add_argument("--retries", type=int, default=3, help="retries per scan (worker lost, I/O or device error)")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    args = p.parse_args(argv)
    from . import batch

    try:
        report = batch.synth_dataset(
            args.spec,
            args.count,
            args.out,
            address=args.ray,
            serial=args.serial,
            device=args.device,
            retries=args.retries,
            progress=not args.quiet,
        )
    except (OSError, ValueError, ModuleNotFoundError) as e:
        print(f"gcls-dataset: error: {e}", file=sys.stderr)
        return 1
    print(
        f"{len(report.results)} scans in {args.out}: {report.made} made, "
        f"{len(report.results) - report.made} skipped, {report.seconds:.2f} s, "
        f"{report.per_second:.2f} scans/s"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
