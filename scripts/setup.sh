#!/usr/bin/env bash
# Create the project venv (.venv) with Python 3.12 and install lerobot_casil (editable) with its test extra.
# Idempotent: an existing .venv is reused, and re-installed into only when pyproject.toml changed.
set -euo pipefail
cd "$(dirname "$0")/.."

# Print the absolute path of a Python 3.12 interpreter: python3.12 on PATH, else pyenv's 3.12.
find_python() {
  local probe='import sys; assert sys.version_info[:2] == (3, 12); print(sys.executable)'
  python3.12 -c "$probe" 2>/dev/null && return 0
  if command -v pyenv >/dev/null 2>&1; then
    local prefix
    prefix=$(pyenv prefix 3.12 2>/dev/null || true)
    [ -n "$prefix" ] && "$prefix/bin/python" -c "$probe" 2>/dev/null && return 0
    for cand in "$(pyenv root)"/versions/3.12*/bin/python; do
      [ -x "$cand" ] && "$cand" -c "$probe" 2>/dev/null && return 0
    done
  fi
  return 1
}

if [ ! -x .venv/bin/python ]; then
  PY=$(find_python) || { echo "setup: no Python 3.12 found (LeRobot 0.6 needs it); install python3.12 or pyenv 3.12" >&2; exit 1; }
  echo "setup: creating .venv with $PY"
  "$PY" -m venv .venv
fi
# (Re)install when the package is missing or pyproject.toml changed since the last install (new dependencies).
STAMP=.venv/.lerobot_casil_pyproject.sha256
if ! .venv/bin/python -c 'import lerobot_policy_casil' >/dev/null 2>&1 || ! sha256sum -c --status "$STAMP" 2>/dev/null; then
  # PyPI's Linux torch is a CUDA build: the venv takes about 6.5 GB. pip's wheel cache would hold a second copy
  # of the downloads, so it is off; and a full disk is reported before the install, not half-way through it.
  free_kb=$(df -Pk . | awk 'NR == 2 {print $4}')
  if ! .venv/bin/python -c 'import torch' >/dev/null 2>&1 && [ "${free_kb:-0}" -lt $((7 * 1024 * 1024)) ]; then
    echo "setup: $(pwd) has $((free_kb / 1024)) MB free; the install needs about 7 GB (torch with its CUDA" \
         "libraries). Free some space (old venvs, outputs/) and rerun." >&2
    exit 1
  fi
  export PIP_NO_CACHE_DIR=1
  .venv/bin/python -m pip install -q --upgrade pip
  .venv/bin/python -m pip install -q -e ".[test]"
  sha256sum pyproject.toml >"$STAMP"
fi
echo "setup: ready ($(.venv/bin/python --version))"
