#!/usr/bin/env bash
# Runs a command with libtorch set up for the `tch` crate (tch 0.26 needs libtorch 2.13.0).
#
#   scripts/with-torch.sh cargo test --release
#
# libtorch comes from, in order: $LIBTORCH (an unpacked libtorch 2.13.0); a Python whose
# torch is 2.13.0 ($GRTP_PYTHON, else .venv/bin/python, else python3); or, when none has
# it, torch==2.13.0 installed from PyPI into the project-local .venv (about 5 GB, once,
# with numpy and safetensors for the Python package's tests).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
want="2.13.0"

torch_version() { "$1" -c "import torch; print(torch.__version__.split('+')[0])" 2>/dev/null || true; }

if [ -n "${LIBTORCH:-}" ]; then
  lib="$LIBTORCH/lib"
else
  py=""
  for cand in "${GRTP_PYTHON:-}" "$root/.venv/bin/python" python3; do
    [ -n "$cand" ] && command -v "$cand" >/dev/null 2>&1 || continue
    if [ "$(torch_version "$cand")" = "$want" ]; then py="$cand"; break; fi
  done
  if [ -z "$py" ]; then
    echo "with-torch: installing torch==$want into $root/.venv (once; about 5 GB)" >&2
    [ -x "$root/.venv/bin/python" ] || python3 -m venv "$root/.venv"
    "$root/.venv/bin/pip" install --quiet "torch==$want"
    py="$root/.venv/bin/python"
  fi
  # The project's .venv also serves the Python package's tests (python/grtp_tasks).
  if [ "$py" = "$root/.venv/bin/python" ] && ! "$py" -c "import numpy, safetensors" 2>/dev/null; then
    echo "with-torch: installing numpy and safetensors into $root/.venv (once)" >&2
    "$root/.venv/bin/pip" install --quiet numpy safetensors
  fi
  export PATH="$(dirname "$py"):$PATH"
  export LIBTORCH_USE_PYTORCH=1
  lib="$("$py" -c "import os, torch; print(os.path.join(os.path.dirname(torch.__file__), 'lib'))")"
fi
export LD_LIBRARY_PATH="$lib${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}"
# libgomp's waiting threads spin (300 000 rounds by default) and collapse processes or
# test threads sharing the cores; grtp limits the spin to what the binary restarts itself
# with (gomp_spin_count in src/cpu.rs: 300 on AMD, else 10 000), set here so test
# binaries get it too and the binary needs no restart.
if [ -z "${GOMP_SPINCOUNT:-}" ] && [ -z "${OMP_WAIT_POLICY:-}" ]; then
  if grep -qm1 '^vendor_id.*AuthenticAMD' /proc/cpuinfo 2>/dev/null; then
    export GOMP_SPINCOUNT=300
  else
    export GOMP_SPINCOUNT=10000
  fi
fi
exec "$@"
