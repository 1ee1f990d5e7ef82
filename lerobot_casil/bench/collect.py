"""Recording scripted-expert demonstrations into a local LeRobotDataset (v3) with cognition priors.

    casil-collect --env fetch --num-episodes 20 --root data/casil_fetch [--images [--videos]] [--seed 0]
    casil-collect --env kitchen --num-episodes 20 --root data/kitchen_cam --images --videos --robot-state-only
    casil-collect --env kitchen --num-episodes 60 --root data/kitchen_orders --orders 0123 1023 --episode-length 360

Writes, inside --root:
- the LeRobotDataset (only successful episodes are kept; the rejection rate is printed);
- ``cognition_priors/<task slug>.txt``: the task's prior file (with a ``# task:`` header), copied from
  ``configs/priors`` content shipped with the package;
- ``expert_phases.json``: the expert's own phase per frame, {episode_index: [phase, ...]}: the position, in the
  episode's prior list, of the skill the expert is doing. It is not a dataset feature and no training code
  reads it; it exists only to score alignment (and for oracle labels, ``casil-annotate --from-expert-phases``).

Kitchen can also demonstrate other subtask orders (``--orders 0123 1023 ...``): one task string and prior file
per order, episodes cycling through them (see `lerobot_casil.bench.envs.kitchen.kitchen_task`).

The dataset is built in a temporary sibling folder and renamed into place at the end, so an interrupted run
leaves no folder that looks like a complete dataset. Episode k is rolled out from env seed
``1_000_000 + 100_000 * seed + attempt`` (attempts count rejected episodes too), so the same arguments give the
same data and evaluation seeds (lerobot-eval's default start seed is 1000) never overlap the demos.
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lerobot_casil.alignment.scoring import PHASES_FILENAME
from lerobot_casil.priors import DATASET_PRIORS_DIRNAME, slugify, write_prior_file

SEED_OFFSET = 1_000_000


@dataclass
class EnvSpec:
    make_env: Callable
    make_expert: Callable
    task: str
    priors: list[str]
    fps: int
    robot_type: str
    # order -> (task string, priors), for an env whose subtasks can be done in any order (kitchen); None: one order
    task_for_order: Callable | None = None


def _fetch_spec(images: bool, image_size: int, expert_noise: float, seed: int) -> EnvSpec:
    from lerobot_casil.bench.envs.fetch import FETCH_PRIORS, FETCH_TASK, FetchPickPlaceEnv
    from lerobot_casil.bench.experts.fetch import FetchExpert

    return EnvSpec(
        make_env=lambda **kw: FetchPickPlaceEnv(
            obs_type="pixels_agent_pos" if images else "state", image_size=image_size, **kw
        ),
        make_expert=lambda: FetchExpert(action_noise=expert_noise, seed=seed),
        task=FETCH_TASK,
        priors=FETCH_PRIORS,
        fps=25,
        robot_type="fetch",
    )


def _maze_spec(images: bool, image_size: int, expert_noise: float, seed: int) -> EnvSpec:
    from lerobot_casil.bench.envs.maze import MAZE_PRIORS, MAZE_TASK, MazeTourEnv
    from lerobot_casil.bench.experts.maze import MazeExpert

    return EnvSpec(
        make_env=lambda **kw: MazeTourEnv(obs_type="pixels_agent_pos" if images else "state", image_size=image_size,
                                          **kw),
        make_expert=lambda: MazeExpert(action_noise=expert_noise, seed=seed),
        task=MAZE_TASK,
        priors=MAZE_PRIORS,
        fps=50,
        robot_type="point_maze",
    )


def _kitchen_spec(images: bool, image_size: int, expert_noise: float, seed: int) -> EnvSpec:
    from lerobot_casil.bench.envs.kitchen import KITCHEN_PRIORS, KITCHEN_TASK, KitchenEnv, kitchen_task
    from lerobot_casil.bench.experts.kitchen import KitchenExpert

    return EnvSpec(
        make_env=lambda **kw: KitchenEnv(obs_type="pixels_agent_pos" if images else "state", image_size=image_size,
                                         **kw),
        make_expert=lambda order=None: KitchenExpert(action_noise=expert_noise, seed=seed, order=order),
        task=KITCHEN_TASK,
        priors=KITCHEN_PRIORS,
        fps=12,
        robot_type="franka",
        task_for_order=kitchen_task,
    )


ENVS = {"fetch": _fetch_spec, "kitchen": _kitchen_spec, "maze": _maze_spec}


def dataset_features(env, images: bool, robot_state_only: bool = False, videos: bool = False) -> dict:
    """The dataset's features for `env`; `robot_state_only` leaves out `observation.environment_state` (object
    and landmark state), as in most real LeRobot datasets, which record only the robot's joints and cameras;
    `videos` stores the camera as a `video` feature (MP4 files), as `lerobot-record` does."""
    space = env.observation_space
    feats = {"observation.state": {"dtype": "float32", "shape": space["agent_pos"].shape, "names": None}}
    if not robot_state_only:
        feats["observation.environment_state"] = {
            "dtype": "float32",
            "shape": space["environment_state"].shape,
            "names": None,
        }
    feats["action"] = {"dtype": "float32", "shape": env.action_space.shape, "names": None}
    if images:
        feats["observation.image"] = {
            "dtype": "video" if videos else "image",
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
    orders: list[list[int]] | None = None,
    episode_length: int | None = None,
    robot_state_only: bool = False,
    videos: bool = False,
) -> dict:
    """Collect `num_episodes` successful expert episodes into a new dataset at `root`. Returns a summary dict.

    `orders` (kitchen only): subtask orders to demonstrate, e.g. [[0, 1, 2, 3], [1, 0, 2, 3]]; episode i does
    them in ``orders[i % len(orders)]``, under that order's task string and with its own prior file, so the
    dataset has one task per order. `episode_length`: the env's step limit (default: the env's own); orders
    other than the prior's take longer (the expert homes the arm between subtasks). `robot_state_only`: record
    no `observation.environment_state` (see `dataset_features`). `videos` (with `images`): the camera as an MP4
    video feature, encoded by LeRobot when each episode is saved."""

    if env_name not in ENVS:
        raise ValueError(f"Unknown env {env_name!r}; choose one of {sorted(ENVS)}.")
    if num_episodes < 1:
        raise ValueError(f"--num-episodes must be at least 1, got {num_episodes}.")
    root = Path(root)
    check_new_root(root)
    if videos and not images:
        raise ValueError("videos=True stores the camera as video; it needs images=True.")
    if episode_length is not None and episode_length < 1:
        raise ValueError(f"--episode-length must be at least 1, got {episode_length}.")
    spec = ENVS[env_name](images, image_size, expert_noise, seed)
    if orders:
        if spec.task_for_order is None:
            raise ValueError(f"--orders is only for envs whose subtasks can be done in any order (kitchen), not {env_name}.")
        variants = [(*spec.task_for_order(list(o)), spec.make_expert(list(o))) for o in orders]  # may raise
    else:
        variants = [(spec.task, spec.priors, spec.make_expert())]
    env = spec.make_env(**({} if episode_length is None else {"max_episode_steps": episode_length}))
    features = dataset_features(env, images, robot_state_only, videos)
    attempts, lengths = 0, []

    def episodes():
        nonlocal attempts
        from tqdm import tqdm

        bar = tqdm(total=num_episodes, desc=f"casil-collect {env_name}", disable=not progress, unit="ep")
        kept = 0
        while kept < num_episodes:
            if attempts >= max_attempts_factor * num_episodes:
                raise RuntimeError(f"The {env_name} expert succeeded in only {kept} of {attempts} attempts; giving up.")
            task, _, expert = variants[kept % len(variants)]
            frames, ep_phases, success = rollout_expert(env, expert, SEED_OFFSET + 100_000 * seed + attempts)
            attempts += 1
            if not success:
                continue
            kept += 1
            lengths.append(len(frames))
            bar.update(1)
            yield task, [{k: v for k, v in f.items() if k in features} for f in frames], ep_phases
        bar.close()

    try:
        write_demo_dataset(
            root, repo_id, spec.fps, spec.robot_type, features, episodes(), {task: priors for task, priors, _ in variants}
        )
    finally:
        env.close()
    summary = {
        "env": env_name,
        "root": str(root),
        "episodes": num_episodes,
        "attempts": attempts,
        "rejection_rate": 1 - num_episodes / attempts,
        "mean_length": float(np.mean(lengths)),
        "task": variants[0][0],
        "tasks": [v[0] for v in variants],
    }
    return summary


def check_new_root(root: Path) -> None:
    if root.exists() and (not root.is_dir() or any(root.iterdir())):
        raise FileExistsError(
            f"{root} already exists and is not empty. Choose another --root or delete it first; "
            "casil-collect never writes into an existing dataset."
        )


def write_demo_dataset(
    root: Path, repo_id: str, fps: int, robot_type: str, features: dict, episodes, priors: dict[str, list[str]]
) -> None:
    """Write demonstrations into a new LeRobotDataset at `root`, with prior files and the true-phase file.

    `episodes` yields (task string, frames: [{feature: value}], phases: [int per frame]); `priors` maps each task
    string to its skill list. The dataset is built in a temporary sibling folder and renamed into place at the
    end, so an interrupted or failed run leaves nothing at `root`."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = Path(root)
    check_new_root(root)
    tmp = root.parent / f".{root.name}.partial-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    root.parent.mkdir(parents=True, exist_ok=True)
    try:
        use_videos = any(f["dtype"] == "video" for f in features.values())
        ds = LeRobotDataset.create(
            repo_id=repo_id, fps=fps, features=features, root=tmp, robot_type=robot_type, use_videos=use_videos
        )
        phases: dict[str, list[int]] = {}
        for task, frames, ep_phases in episodes:
            for frame in frames:
                ds.add_frame({**frame, "task": task})
            ds.save_episode()
            phases[str(len(phases))] = [int(p) for p in ep_phases]
        ds.finalize()
        (tmp / PHASES_FILENAME).write_text(json.dumps(phases))
        for task, skills in priors.items():
            write_prior_file(tmp / DATASET_PRIORS_DIRNAME / f"{slugify(task)}.txt", task, skills)
        if root.exists():
            root.rmdir()  # empty folder (checked above)
        os.replace(tmp, root)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def reuse_or_build(root: Path, episodes: int, build: Callable[[], object], what: str) -> Path:
    """`root` if it already holds at least `episodes` episodes, else `build()` it there (reports reuse their
    datasets); a folder with fewer episodes is an error, not silently extended."""
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    if root.exists():
        have = LeRobotDatasetMetadata("local/report", root=root).total_episodes
        if have >= episodes:
            return root
        raise SystemExit(f"{root} holds {have} episodes, fewer than {episodes}: delete it to rebuild.")
    print(f"building {episodes} demos of {what} into {root}", flush=True)
    build()
    return root
