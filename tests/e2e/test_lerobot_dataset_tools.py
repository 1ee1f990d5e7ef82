"""LeRobot's dataset tools on a `casil-collect` dataset, followed by this plugin's CLIs, in subprocesses as a user
runs them: `lerobot-edit-dataset` (delete episodes, merge two datasets) -> `casil-annotate` -> `lerobot-train`.

LeRobot's tools copy only LeRobot's own files, so an edited dataset has no `cognition_priors/` folder: the prior
file is given again (`casil-annotate --priors`, `--policy.priors_path`), and without it both CLIs say so."""

import json

from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
from support.cli import run

from lerobot_casil.alignment.subtasks import read_subtask_rows
from lerobot_casil.bench.collect import collect
from lerobot_casil.bench.envs.fetch import FETCH_PRIORS, FETCH_TASK
from lerobot_casil.priors import DATASET_PRIORS_DIRNAME



def train(root, repo_id, out_dir, *extra):
    run("lerobot-train", f"--dataset.root={root}", f"--dataset.repo_id={repo_id}", "--policy.type=casil",
        "--policy.text_encoder=hashing", "--steps=4", "--batch_size=8", "--num_workers=0", "--policy.device=cpu",
        "--policy.push_to_hub=false", "--wandb.enable=false", "--save_freq=4", f"--output_dir={out_dir}", *extra)
    config = json.loads((out_dir / "checkpoints" / "last" / "pretrained_model" / "config.json").read_text())
    assert config["task_priors"] == {FETCH_TASK: FETCH_PRIORS}


def test_merge_delete_annotate_then_train_on_the_annotations(fetch_dataset, tmp_path):
    """merge two collected datasets -> delete episodes -> casil-annotate (refused without --priors) ->
    lerobot-train on the annotations (refused without --policy.priors_path)."""
    other = tmp_path / "other"
    collect("fetch", 3, other, "local/casil_fetch", seed=1, progress=False)
    merged = tmp_path / "merged"
    run("lerobot-edit-dataset", "--new_repo_id=local/merged", f"--new_root={merged}", "--operation.type=merge",
        "--operation.repo_ids=['local/casil_fetch', 'local/casil_fetch']",
        f"--operation.roots=['{fetch_dataset}', '{other}']")
    assert LeRobotDatasetMetadata("local/merged", root=merged).total_episodes == 15

    cut = tmp_path / "cut"
    run("lerobot-edit-dataset", "--repo_id=local/merged", f"--root={merged}", "--new_repo_id=local/cut",
        f"--new_root={cut}", "--operation.type=delete_episodes", "--operation.episode_indices=[0, 3, 7]")
    meta = LeRobotDatasetMetadata("local/cut", root=cut)
    assert meta.total_episodes == 12 and not (cut / DATASET_PRIORS_DIRNAME).exists()

    refused = run("casil-annotate", f"--root={cut}", "--repo-id=local/cut", ok=False)
    assert refused.returncode != 0 and "--priors" in refused.stderr and "lerobot-edit-dataset" in refused.stderr
    priors = fetch_dataset / DATASET_PRIORS_DIRNAME
    run("casil-annotate", f"--root={cut}", "--repo-id=local/cut", f"--priors={priors}",
        f"--report-dir={tmp_path / 'report'}")
    rows = read_subtask_rows(cut, LeRobotDatasetMetadata("local/cut", root=cut).features)
    assert sorted(rows) == list(range(12))  # LeRobot renumbers the episodes that are left
    assert all([skill for _, skill in episode_rows] == FETCH_PRIORS for episode_rows in rows.values())

    refused = run("lerobot-train", f"--dataset.root={cut}", "--dataset.repo_id=local/cut", "--policy.type=casil",
                  "--policy.text_encoder=hashing", "--policy.aligner=annotations", "--steps=1", "--policy.device=cpu",
                  "--policy.push_to_hub=false", "--wandb.enable=false", f"--output_dir={tmp_path / 'refused'}",
                  ok=False)
    assert refused.returncode != 0 and "priors_path" in refused.stderr + refused.stdout
    train(cut, "local/cut", tmp_path / "train", "--policy.aligner=annotations", f"--policy.priors_path={priors}")
