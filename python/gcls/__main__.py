"""``python -m gcls dataset SPEC.toml -o DIR [--ray ADDRESS]``: see :mod:`gcls.dataset`."""

import sys

from .dataset import main

if __name__ == "__main__":
    argv = sys.argv[1:]
    if not argv or argv[0] != "dataset":
        print("usage: python -m gcls dataset SPEC.toml -o DIR [-n N] [--ray ADDRESS]", file=sys.stderr)
        sys.exit(2)
    sys.exit(main(argv[1:]))
