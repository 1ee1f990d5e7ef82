"""Running the console scripts of this venv in subprocesses, offline, as a user would."""

import os
import subprocess
import sys

BIN = os.path.dirname(sys.executable)
ENV = {**os.environ, "HF_HUB_OFFLINE": "1", "MUJOCO_GL": "egl"}


def run(*args, ok=True):
    """Run the console script `args[0]` with the rest as its arguments; with `ok`, assert it succeeded."""
    out = subprocess.run([os.path.join(BIN, args[0]), *args[1:]], capture_output=True, text=True, timeout=600,
                         env=ENV)
    if ok:
        assert out.returncode == 0, f"{args[0]} failed:\n{out.stdout[-2000:]}\n{out.stderr[-4000:]}"
    return out
