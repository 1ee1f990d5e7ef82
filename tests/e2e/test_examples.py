"""The user examples under examples/ run as documented (tiny settings): train from Python, annotate with one's
own prior file, watch and steer the checkpoint."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def _run(cmd, cwd=REPO, timeout=600):
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"),
           "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}"}
    out = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-3000:]
    return out.stdout


def test_train_from_python_then_watch_and_steer(fetch_dataset, tmp_path):
    root = tmp_path / "fetch"
    shutil.copytree(fetch_dataset, root)
    ckpt = tmp_path / "casil"
    out = _run([sys.executable, "examples/train_from_python.py", "--root", str(root), "--out", str(ckpt),
                "--steps", "20"])
    assert "step 20: loss" in out and "reloaded a CasILPolicy with 4 skills" in out
    assert (ckpt / "model.safetensors").is_file() and (ckpt / "policy_preprocessor.json").is_file()

    out = _run([sys.executable, "examples/watch_and_steer.py", "--policy.path", str(ckpt), "--max-steps", "30"])
    commanded = out.split("episode 2, commanded order [3, 2, 1, 0]:")[1]
    first_skill = commanded.strip().splitlines()[0]
    assert first_skill.startswith("step   0:") and "Hold the block at the target." in first_skill, out


def test_annotate_with_your_priors(fetch_dataset, tmp_path):
    root = tmp_path / "fetch"
    shutil.copytree(fetch_dataset, root)
    repo = tmp_path / "repo"  # the script writes under outputs/ of the folder it runs in
    repo.mkdir()
    (repo / "examples").mkdir()
    shutil.copy(REPO / "examples" / "annotate_with_your_priors.sh", repo / "examples")
    (repo / ".venv").symlink_to(Path(sys.executable).parents[1])
    out = _run(["bash", "examples/annotate_with_your_priors.sh", str(root)], cwd=repo)
    assert "| Reach over the block. |" in out and "Against the expert's true phases" in out
    assert (repo / "outputs/examples/annotate_report/timelines.png").stat().st_size > 0
