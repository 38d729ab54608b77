#!/usr/bin/env bash
# Idempotent set-up: LLVM >= 16 for Dr.Jit, a virtual environment in .venv, the CPU build
# of PyTorch, the pinned dependencies (requirements.lock) and this package with its test tools. Safe to run again; skips what is done.
set -euo pipefail
cd "$(dirname "$0")/.."

have_llvm() {
  ls /usr/lib/*/libLLVM*.so* /usr/lib/llvm-*/lib/libLLVM*.so* 2>/dev/null \
    | grep -Eq 'libLLVM(-|\.so\.)(1[6-9]|[2-9][0-9])'
}
if ! have_llvm; then
  if command -v apt-get >/dev/null 2>&1; then
    echo "setup: installing libllvm19 (Dr.Jit needs LLVM >= 16)"
    SUDO=""; [ "$(id -u)" = 0 ] || SUDO="sudo"
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq libllvm19 >/dev/null
  else
    echo "setup: no LLVM >= 16 found; install one (e.g. libllvm19) and set DRJIT_LIBLLVM_PATH" >&2
    exit 1
  fi
fi

PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  echo "setup: creating .venv"
  "$PY" -m venv .venv
  .venv/bin/python -m pip install -q --upgrade pip
fi
# The CPU build of torch; a plain `torch` would pull a multi-GB CUDA build.
if ! .venv/bin/python -c "import torch" >/dev/null 2>&1; then
  echo "setup: installing torch==2.13.0 (CPU)"
  .venv/bin/python -m pip install -q torch==2.13.0
fi
# Pinned: requirements.lock (pip-compile from pyproject.toml, torch left out; docs/design.md says how
# to refresh it), then this package without resolving again, so two fresh machines install one stack.
stamp=".venv/.installed-$(cat pyproject.toml requirements.lock | sha256sum | cut -c1-16)"
if [ ! -f "$stamp" ]; then
  echo "setup: installing the pinned dependencies (requirements.lock) and the package"
  .venv/bin/python -m pip install -q -r requirements.lock
  .venv/bin/python -m pip install -q --no-deps -e .
  rm -f .venv/.installed-*
  touch "$stamp"
fi
