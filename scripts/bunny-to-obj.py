#!/usr/bin/env python3
"""Convert the npm package `bunny` (index.js with `positions` and `cells`) to a Wavefront OBJ.

Usage: python3 scripts/bunny-to-obj.py path/to/package/index.js assets/bunny.obj

Standard library only. Vertices are written unchanged (units as in the source, Y up);
cells are 0-based triangles and become 1-based OBJ faces, winding unchanged.
"""

import json
import re
import sys


def read_arrays(path):
    text = open(path, encoding="utf-8").read()
    arrays = {}
    for name in ("positions", "cells"):
        m = re.search(r"exports\." + name + r"\s*=\s*(\[.*?\]\])", text, re.S)
        if m is None:
            sys.exit(f"{path}: no exports.{name} array found")
        arrays[name] = json.loads(m.group(1))
    return arrays["positions"], arrays["cells"]


def main():
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    src, dst = sys.argv[1], sys.argv[2]
    positions, cells = read_arrays(src)
    n = len(positions)
    for i, c in enumerate(cells):
        if len(c) != 3 or any(not (0 <= k < n) for k in c):
            sys.exit(f"{src}: cell {i} is not a triangle of valid indices: {c}")
    lo = [min(p[a] for p in positions) for a in range(3)]
    hi = [max(p[a] for p in positions) for a in range(3)]
    with open(dst, "w", encoding="utf-8", newline="\n") as f:
        f.write("# Stanford bunny, converted from the npm package `bunny` by scripts/bunny-to-obj.py\n")
        f.write(f"# {n} vertices, {len(cells)} triangles; units as in the source; see assets/PROVENANCE.md\n")
        for p in positions:
            f.write("v {} {} {}\n".format(*(repr(float(x)) for x in p)))
        for c in cells:
            f.write("f {} {} {}\n".format(*(k + 1 for k in c)))
    print(f"{dst}: {n} vertices, {len(cells)} triangles, bounds min {lo} max {hi}")


if __name__ == "__main__":
    main()
