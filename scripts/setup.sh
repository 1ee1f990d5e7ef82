#!/usr/bin/env bash
# Create the project venv (.venv) with Python 3.12 and install lerobot_casil (editable) with its test extra.
# Idempotent: an existing .venv with the package installed is reused.
set -euo pipefail
cd "$(dirname "$0")/.."

find_python() {
  for cand in python3.12 "$(command -v pyenv >/dev/null 2>&1 && pyenv prefix 3.12 2>/dev/null)/bin/python" \
              "$(command -v pyenv >/dev/null 2>&1 && pyenv root 2>/dev/null)"/versions/3.12*/bin/python; do
    [ -n "$cand" ] || continue
    if "$cand" -c 'import sys; assert sys.version_info[:2] == (3, 12)' >/dev/null 2>&1; then
      echo "$cand"; return 0
    fi
    if PYENV_VERSION=3.12 "$cand" -c 'import sys; assert sys.version_info[:2] == (3, 12)' >/dev/null 2>&1; then
      echo "$cand"; return 0
    fi
  done
  return 1
}

if [ ! -x .venv/bin/python ]; then
  PY=$(find_python) || { echo "setup: no Python 3.12 found (LeRobot 0.6 needs it); install python3.12 or pyenv 3.12" >&2; exit 1; }
  echo "setup: creating .venv with $PY"
  "$PY" -m venv .venv
fi
if ! .venv/bin/python -c 'import lerobot_policy_casil' >/dev/null 2>&1; then
  .venv/bin/python -m pip install -q --upgrade pip
  .venv/bin/python -m pip install -q -e ".[test]"
fi
echo "setup: ready ($(.venv/bin/python --version))"
