#!/usr/bin/env bash
# Builds the Python package gcls (python/: pyo3 + maturin, one abi3 wheel) and runs its pytest
# suite (python/tests). On a fresh Debian machine with CPython >= 3.9 and pip it creates the
# venv (installing python3-venv with apt-get when that is missing and we are root), installs
# maturin, numpy, pytest, ray and pillow from PyPI, builds and installs the wheel and runs pytest; exit
# status non-zero on any failure. Reruns reuse the venv (pip runs again only when the
# requirements below change) and cargo's incremental build.
#   GCLS_PY_VENV   the venv (default: python/.venv)
#   PYTHON         the interpreter that creates it (default: python3)
#   extra arguments go to pytest (e.g. -k decode)
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
cd "$root"
venv="${GCLS_PY_VENV:-$root/python/.venv}"
python="${PYTHON:-python3}"
# pillow: the tests read the CLI's PNG frames with it.
requirements=("maturin>=1.9,<2" "numpy>=1.24" "pytest>=7" "ray>=2.9" "pillow>=9")

# The GPU tests run on whatever Vulkan driver is present (lavapipe on CI), and fail rather than
# skip when GCLS_REQUIRE_GPU=1 and there is none, as the Rust tests do.
export WGPU_BACKEND="${WGPU_BACKEND:-vulkan}"
export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-/tmp}"

if [ ! -x "$venv/bin/python" ]; then
  if ! "$python" -c 'import ensurepip, venv' 2>/dev/null; then
    if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
      echo "test-python: installing python3-venv"
      apt-get update -qq
      DEBIAN_FRONTEND=noninteractive apt-get install -y -qq python3-venv >/dev/null
    else
      echo "test-python: $python has no venv/ensurepip module (Debian: apt-get install python3-venv)" >&2
      exit 1
    fi
  fi
  echo "test-python: creating $venv"
  rm -rf "$venv"
  "$python" -m venv "$venv"
fi
stamp="$venv/.gcls-requirements"
if [ "$(cat "$stamp" 2>/dev/null)" != "${requirements[*]}" ]; then
  echo "test-python: installing ${requirements[*]}"
  "$venv/bin/python" -m pip install -q --upgrade pip
  "$venv/bin/python" -m pip install -q "${requirements[@]}"
  echo "${requirements[*]}" > "$stamp"
fi

# The CLI the parity tests compare against, and the wheel (release profile, shared target/).
cargo build --release --bin gcls
wheels="$root/target/python-wheels"
rm -rf "$wheels"
"$venv/bin/maturin" build --release --quiet -m python/Cargo.toml -i "$venv/bin/python" -o "$wheels"
"$venv/bin/python" -m pip install -q --force-reinstall --no-deps "$wheels"/gcls-*.whl

export GCLS_BIN="${CARGO_TARGET_DIR:-$root/target}/release/gcls"
# From the repository root: python/gcls (sources without the extension) must not shadow the
# installed package.
exec "$venv/bin/python" -m pytest -q -p no:cacheprovider python/tests "$@"
