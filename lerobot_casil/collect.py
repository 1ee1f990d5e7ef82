"""`casil-collect`: record scripted-expert demonstrations into a local LeRobotDataset (v3) with cognition priors.

    casil-collect --env fetch --num-episodes 20 --root data/casil_fetch [--images] [--seed 0]

Writes, inside --root:
- the LeRobotDataset (only successful episodes are kept; the rejection rate is printed);
- ``cognition_priors/<task slug>.txt``: the task's prior file (with a ``# task:`` header), copied from
  ``configs/priors`` content shipped with the package;
- ``expert_phases.json``: the expert's own phase per frame, {episode_index: [phase, ...]}. It is not a dataset
  feature and no training code reads it; it exists only to score alignment.

The dataset is built in a temporary sibling folder and renamed into place at the end, so an interrupted run
leaves no folder that looks like a complete dataset. Episode k is rolled out from env seed
``1_000_000 + 100_000 * seed + attempt`` (attempts count rejected episodes too), so the same arguments give the
same data and evaluation seeds (lerobot-eval's default start seed is 1000) never overlap the demos.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lerobot_casil.priors import DATASET_PRIORS_DIRNAME, slugify, write_prior_file

PHASES_FILENAME = "expert_phases.json"
SEED_OFFSET = 1_000_000


@dataclass
class EnvSpec:
    make_env: Callable
    make_expert: Callable
    task: str
    priors: list[str]
    fps: int
    robot_type: str


def _fetch_spec(images: bool, image_size: int, expert_noise: float, seed: int) -> EnvSpec:
    from lerobot_casil.envs.fetch import FETCH_PRIORS, FETCH_TASK, FetchPickPlaceEnv
    from lerobot_casil.experts.fetch import FetchExpert

    return EnvSpec(
        make_env=lambda: FetchPickPlaceEnv(
            obs_type="pixels_agent_pos" if images else "state", image_size=image_size
        ),
        make_expert=lambda: FetchExpert(action_noise=expert_noise, seed=seed),
        task=FETCH_TASK,
        priors=FETCH_PRIORS,
        fps=25,
        robot_type="fetch",
    )


def _maze_spec(images: bool, image_size: int, expert_noise: float, seed: int) -> EnvSpec:
    from lerobot_casil.envs.maze import MAZE_PRIORS, MAZE_TASK, MazeTourEnv
    from lerobot_casil.experts.maze import MazeExpert

    return EnvSpec(
        make_env=lambda: MazeTourEnv(obs_type="pixels_agent_pos" if images else "state", image_size=image_size),
        make_expert=lambda: MazeExpert(action_noise=expert_noise, seed=seed),
        task=MAZE_TASK,
        priors=MAZE_PRIORS,
        fps=50,
        robot_type="point_maze",
    )


def _kitchen_spec(images: bool, image_size: int, expert_noise: float, seed: int) -> EnvSpec:
    from lerobot_casil.envs.kitchen import KITCHEN_PRIORS, KITCHEN_TASK, KitchenEnv
    from lerobot_casil.experts.kitchen import KitchenExpert

    return EnvSpec(
        make_env=lambda: KitchenEnv(obs_type="pixels_agent_pos" if images else "state", image_size=image_size),
        make_expert=lambda: KitchenExpert(action_noise=expert_noise, seed=seed),
        task=KITCHEN_TASK,
        priors=KITCHEN_PRIORS,
        fps=12,
        robot_type="franka",
    )


ENVS = {"fetch": _fetch_spec, "kitchen": _kitchen_spec, "maze": _maze_spec}


def dataset_features(env, images: bool) -> dict:
    space = env.observation_space
    feats = {
        "observation.state": {"dtype": "float32", "shape": space["agent_pos"].shape, "names": None},
        "observation.environment_state": {
            "dtype": "float32",
            "shape": space["environment_state"].shape,
            "names": None,
        },
        "action": {"dtype": "float32", "shape": env.action_space.shape, "names": None},
    }
    if images:
        feats["observation.image"] = {
            "dtype": "image",
            "shape": space["pixels"].shape,
            "names": ["height", "width", "channel"],
        }
    return feats


def rollout_expert(env, expert, seed: int) -> tuple[list[dict], list[int], bool]:
    obs, _ = env.reset(seed=seed)
    expert.reset()
    frames, phases = [], []
    for _ in range(env._max_episode_steps):
        action, phase = expert.act(env.raw_obs)
        frame = {
            "observation.state": obs["agent_pos"],
            "observation.environment_state": obs["environment_state"],
            "action": action,
        }
        if "pixels" in obs:
            frame["observation.image"] = obs["pixels"]
        frames.append(frame)
        phases.append(int(phase))
        obs, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            break
    return frames, phases, bool(info["is_success"])


def collect(
    env_name: str,
    num_episodes: int,
    root: Path,
    repo_id: str,
    seed: int = 0,
    images: bool = False,
    image_size: int = 96,
    expert_noise: float = 0.05,
    max_attempts_factor: int = 3,
    progress: bool = True,
) -> dict:
    """Collect `num_episodes` successful expert episodes into a new dataset at `root`. Returns a summary dict."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from tqdm import tqdm

    if env_name not in ENVS:
        raise ValueError(f"Unknown env {env_name!r}; choose one of {sorted(ENVS)}.")
    if num_episodes < 1:
        raise ValueError(f"--num-episodes must be at least 1, got {num_episodes}.")
    root = Path(root)
    if root.exists() and (not root.is_dir() or any(root.iterdir())):
        raise FileExistsError(
            f"{root} already exists and is not empty. Choose another --root or delete it first; "
            "casil-collect never writes into an existing dataset."
        )
    spec = ENVS[env_name](images, image_size, expert_noise, seed)
    env, expert = spec.make_env(), spec.make_expert()
    tmp = root.parent / f".{root.name}.partial-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    root.parent.mkdir(parents=True, exist_ok=True)
    try:
        ds = LeRobotDataset.create(
            repo_id=repo_id,
            fps=spec.fps,
            features=dataset_features(env, images),
            root=tmp,
            robot_type=spec.robot_type,
            use_videos=False,
        )
        phases: dict[str, list[int]] = {}
        attempts, lengths = 0, []
        bar = tqdm(total=num_episodes, desc=f"casil-collect {env_name}", disable=not progress, unit="ep")
        while len(phases) < num_episodes:
            if attempts >= max_attempts_factor * num_episodes:
                raise RuntimeError(
                    f"The {env_name} expert succeeded in only {len(phases)} of {attempts} attempts; giving up."
                )
            frames, ep_phases, success = rollout_expert(env, expert, SEED_OFFSET + 100_000 * seed + attempts)
            attempts += 1
            if not success:
                continue
            for frame in frames:
                ds.add_frame({**frame, "task": spec.task})
            ds.save_episode()
            phases[str(len(phases))] = ep_phases
            lengths.append(len(frames))
            bar.update(1)
        bar.close()
        ds.finalize()
        (tmp / PHASES_FILENAME).write_text(json.dumps(phases))
        write_prior_file(tmp / DATASET_PRIORS_DIRNAME / f"{slugify(spec.task)}.txt", spec.task, spec.priors)
        if root.exists():
            root.rmdir()  # empty folder (checked above)
        os.replace(tmp, root)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    finally:
        env.close()
    summary = {
        "env": env_name,
        "root": str(root),
        "episodes": num_episodes,
        "attempts": attempts,
        "rejection_rate": 1 - num_episodes / attempts,
        "mean_length": float(np.mean(lengths)),
        "task": spec.task,
    }
    return summary


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="casil-collect", description=__doc__.split("\n\n")[0])
    p.add_argument("--env", default="fetch", choices=sorted(ENVS))
    p.add_argument("--num-episodes", type=int, default=20)
    p.add_argument("--root", type=Path, required=True, help="new (non-existent or empty) dataset folder")
    p.add_argument("--repo-id", default=None, help="dataset repo_id (default local/casil_<env>)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--images", action="store_true", help="also record a camera image (observation.image)")
    p.add_argument("--image-size", type=int, default=96)
    p.add_argument("--expert-noise", type=float, default=0.05, help="std of the expert's action noise")
    args = p.parse_args(argv)
    try:
        s = collect(
            args.env,
            args.num_episodes,
            args.root,
            args.repo_id or f"local/casil_{args.env}",
            seed=args.seed,
            images=args.images,
            image_size=args.image_size,
            expert_noise=args.expert_noise,
        )
    except (FileExistsError, ValueError, RuntimeError) as e:
        print(f"casil-collect: error: {e}", file=sys.stderr)
        sys.exit(2)
    print(
        f"Collected {s['episodes']} episodes of {s['env']} into {s['root']} "
        f"({s['attempts']} attempts, rejection rate {s['rejection_rate']:.1%}, mean length {s['mean_length']:.1f})"
    )


if __name__ == "__main__":
    main()
