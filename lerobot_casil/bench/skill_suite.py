"""The skill-finding suite: multi-skill tasks with known true phases, to score aligners on tasks they were not
designed on.

Each task is written as an ordinary LeRobotDataset (with its prior file and `expert_phases.json`, as
`casil-collect` writes them), so it is scored through the same path a user's data takes (`casil-annotate`).
Tasks come from the three MuJoCo benchmark envs (`casil-collect`'s experts, optionally with only the robot's own
state recorded) and from the kinematic tasks of `kinematic_tasks.py`. The split into tuning and test tasks is
fixed once in `benchmarks/skill_suite_split.json`; aligners are designed and tuned on the tuning tasks only.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from lerobot_casil.bench import kinematic_tasks
from lerobot_casil.bench.collect import SEED_OFFSET, collect, write_demo_dataset


@dataclass(frozen=True)
class SuiteTask:
    source: str  # "fetch", "kitchen", "maze" (casil-collect's envs) or "kinematic"
    robot_state_only: bool
    what_differs: str  # between consecutive skills, for the report
    expert: str | None = None  # kinematic_tasks.EXPERTS key
    collect_kwargs: dict = field(default_factory=dict)


SUITE: dict[str, SuiteTask] = {
    "fetch": SuiteTask("fetch", False, "target of the motion, gripper, object carried"),
    "kitchen": SuiteTask("kitchen", False, "which object moves (4 articulated objects)"),
    "maze": SuiteTask("maze", False, "which room is the goal (navigation through walls)"),
    "fetch_robot": SuiteTask("fetch", True, "target of the motion, gripper (no object state)"),
    "kitchen_2013_robot": SuiteTask(
        "kitchen", True, "which object the arm works on, in another order (no object state)",
        collect_kwargs={"orders": [[2, 0, 1, 3]], "episode_length": 360},
    ),
    "maze_robot": SuiteTask("maze", True, "which room is the goal (no landmark state)"),
    "reach3": SuiteTask("kinematic", True, "target of the motion (hidden markers)", "reach3"),
    "reach5": SuiteTask("kinematic", True, "target of the motion (5 hidden markers)", "reach5"),
    "speed": SuiteTask("kinematic", True, "speed only, same direction", "speed"),
    "approach": SuiteTask("kinematic", True, "speed along the same line, then the gripper", "approach"),
    "pick": SuiteTask("kinematic", True, "target, gripper closing, lift", "pick"),
    "pick_place": SuiteTask("kinematic", False, "target, gripper, carried block (5 skills)", "pick_place"),
    "pause": SuiteTask("kinematic", True, "motion, a pause, motion back", "pause"),
    "push": SuiteTask("kinematic", False, "which object moves (contact)", "push"),
}


def build_task(name: str, root: str | Path, num_episodes: int, seed: int = 0, progress: bool = False) -> Path:
    """Write `num_episodes` successful expert demos of suite task `name` as a new LeRobotDataset at `root`."""
    if name not in SUITE:
        raise ValueError(f"Unknown suite task {name!r}; choose one of {sorted(SUITE)}.")
    spec = SUITE[name]
    root = Path(root)
    repo_id = f"local/skill_suite_{name}"
    if spec.source != "kinematic":
        collect(spec.source, num_episodes, root, repo_id, seed=seed, progress=progress,
                robot_state_only=spec.robot_state_only, **spec.collect_kwargs)
        return root
    task, priors = kinematic_tasks.task_info(spec.expert)
    env_state = not spec.robot_state_only

    def episodes():
        kept, attempt = 0, 0
        while kept < num_episodes:
            if attempt >= 5 * num_episodes:
                raise RuntimeError(f"The {name} expert finished only {kept} of {attempt} episodes.")
            out = kinematic_tasks.rollout(spec.expert, SEED_OFFSET + 100_000 * seed + attempt, env_state)
            attempt += 1
            if out is None:
                continue
            kept += 1
            yield task, out[0], out[1]

    def feature(dim):
        return {"dtype": "float32", "shape": (dim,), "names": None}

    features = {"observation.state": feature(kinematic_tasks.ROBOT_STATE_DIM)}
    if env_state:
        features["observation.environment_state"] = feature(kinematic_tasks.ENV_STATE_DIM)
    features["action"] = feature(kinematic_tasks.ACTION_DIM)
    write_demo_dataset(root, repo_id, kinematic_tasks.FPS, "point_gripper", features, episodes(), {task: priors})
    return root
