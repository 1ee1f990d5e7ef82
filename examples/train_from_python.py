"""Train CasIL from Python on a LeRobotDataset, save a checkpoint `lerobot-eval` can load, and reload it.

    .venv/bin/python examples/train_from_python.py --root outputs/examples/fetch_10 --out outputs/examples/casil

Without a dataset at --root it first records 10 Fetch expert demos there (`casil-collect`). This is the core of
what `lerobot-train --policy.type=casil` does; use `lerobot-train` for real runs (checkpoints, resume, logging).
"""

import argparse
import os
import subprocess
import sys
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("MUJOCO_GL", "egl")

import torch
from lerobot.configs import PreTrainedConfig
from lerobot.datasets.factory import resolve_delta_timestamps
from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata
from lerobot.policies.factory import get_policy_class, make_policy, make_pre_post_processors

import lerobot_casil  # noqa: F401  (registers the casil policy type)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--root", type=Path, default=Path("outputs/examples/fetch_10"), help="LeRobotDataset folder")
    p.add_argument("--repo-id", default="local/casil_fetch")
    p.add_argument("--out", type=Path, default=Path("outputs/examples/casil"), help="checkpoint folder to write")
    p.add_argument("--steps", type=int, default=300)
    p.add_argument("--text-encoder", default="hashing",
                   help="'hashing' (no weights) or a transformers text model, e.g. the default MiniLM")
    args = p.parse_args(argv)

    if not (args.root / "meta" / "info.json").is_file():
        collect = Path(sys.executable).parent / "casil-collect"
        subprocess.run([str(collect), "--env", "fetch", "--num-episodes", "10", "--root", str(args.root)], check=True)

    # The policy reads the dataset's tasks and prior files (<root>/cognition_priors/) and aligns the demos.
    meta = LeRobotDatasetMetadata(args.repo_id, root=args.root)
    config = PreTrainedConfig.get_choice_class("casil")(device="cpu", push_to_hub=False, text_encoder=args.text_encoder)
    policy = make_policy(config, ds_meta=meta)
    print(f"tasks and their skills: {policy.config.task_priors}")

    # Each sample carries the last `history_length` steps (LeRobot's delta_timestamps).
    dataset = LeRobotDataset(args.repo_id, root=args.root, delta_timestamps=resolve_delta_timestamps(config, meta))
    preprocess, postprocess = make_pre_post_processors(policy.config, dataset_stats=meta.stats)
    loader = torch.utils.data.DataLoader(dataset, batch_size=32, shuffle=True, drop_last=True)
    optimizer = torch.optim.Adam(policy.parameters(), lr=policy.config.optimizer_lr)

    policy.train()
    step = 0
    while step < args.steps:
        for batch in loader:
            loss, parts = policy.forward(preprocess(batch))
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            step += 1
            if step % 50 == 0 or step == args.steps:
                print(f"step {step}: loss {loss.item():.3f}, cognition accuracy {parts['cognition_acc']:.2f}")
            if step == args.steps:
                break

    # A checkpoint folder as lerobot-train writes one: weights, config, and the pre/post-processors.
    policy.save_pretrained(args.out)
    preprocess.save_pretrained(args.out)
    postprocess.save_pretrained(args.out)
    reloaded = get_policy_class("casil").from_pretrained(args.out)
    print(f"saved {args.out}; reloaded a {type(reloaded).__name__} with {len(reloaded.options)} skills")
    print(f"evaluate it: lerobot-eval --config_path=configs/env/casil_fetch.json --policy.path={args.out}")


if __name__ == "__main__":
    main()
