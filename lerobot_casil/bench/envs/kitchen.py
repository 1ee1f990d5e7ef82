"""Franka kitchen with four skills in order: microwave, kettle, light switch, slide cabinet.

Wraps gymnasium-robotics `FrankaKitchen-v1` (12.5 Hz, 9-D joint-velocity actions in [-1, 1]) with
``tasks_to_complete = ["microwave", "kettle", "light switch", "slide cabinet"]``. Observations follow LeRobot's
conventions:
- ``agent_pos`` (18): the arm's 9 joint positions (7 arm + 2 fingers) and 9 joint velocities;
- ``environment_state`` (21): the positions of every articulated object (burner knobs, light switch, slide
  and hinge cabinets, microwave door, kettle pose);
- ``pixels`` (H, W, 3 uint8) is added with ``obs_type="pixels_agent_pos"``.

Success (terminated, ``info["is_success"]``) is all four subtasks done; ``info["subtasks_completed"]`` counts
them (partial credit), and the reward is 1 per subtask newly completed, so an episode's summed reward (which
`lerobot-eval` reports as `avg_sum_reward`) is the same count. gymnasium-robotics' kitchen resets are deterministic apart from observation noise, so
each reset also perturbs the arm's start joints by up to `init_joint_noise` rad and shifts the kettle by up to
`kettle_jitter` m in x and y, from the reset seed. Perturbations for evaluation: Gaussian action noise
(`action_noise`) and random pushes (`push_prob`: per step, the arm command is replaced by a random one).
Rendering turns off multisampling, shadows and reflections: ~20x faster on a CPU (software EGL).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from lerobot_casil.bench.envs.base import BenchmarkEnv

KITCHEN_SUBTASKS = ["microwave", "kettle", "light switch", "slide cabinet"]
KITCHEN_TASK = "Open the microwave, put the kettle on the top burner, switch on the light and open the slide cabinet."
KITCHEN_PRIORS = [
    "Open the microwave door.",
    "Move the kettle to the top burner.",
    "Flip the light switch.",
    "Slide the cabinet door open.",
]
KETTLE_QPOS = slice(23, 30)  # the kettle's free joint in the model's qpos
_KITCHEN_CLAUSES = ["open the microwave", "put the kettle on the top burner", "switch on the light",
                    "open the slide cabinet"]


def kitchen_task(order: list[int]) -> tuple[str, list[str]]:
    """Task string and prior list for doing the subtasks (0 microwave, 1 kettle, 2 light switch, 3 slide cabinet)
    in `order`; `[0, 1, 2, 3]` gives `KITCHEN_TASK` and `KITCHEN_PRIORS`. The env's success does not depend on
    the order, so every order is the same env; the task string (the goal G) is what tells a policy the order."""
    if sorted(order) != list(range(len(KITCHEN_SUBTASKS))):
        raise ValueError(f"a kitchen order lists each of the subtasks 0..3 once, got {list(order)}")
    clauses = [_KITCHEN_CLAUSES[i] for i in order]
    text = ", ".join(clauses[:-1]) + " and " + clauses[-1] + "."
    return text[0].upper() + text[1:], [KITCHEN_PRIORS[i] for i in order]


class KitchenEnv(BenchmarkEnv):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 12}

    def __init__(
        self,
        obs_type: str = "state",
        image_size: int = 96,
        render_mode: str | None = "rgb_array",
        max_episode_steps: int = 280,
        init_joint_noise: float = 0.03,
        kettle_jitter: float = 0.02,
        action_noise: float = 0.0,
        push_prob: float = 0.0,
        order: list[int] | None = None,
    ):
        task = KITCHEN_TASK if order is None else kitchen_task(order)[0]
        super().__init__(task, obs_type, image_size, render_mode, max_episode_steps, action_noise, push_prob)
        # A commanded order: credit (reward, "subtasks_in_order") only for subtasks done in that order.
        self.order = None if order is None else [KITCHEN_SUBTASKS[i] for i in order]
        import gymnasium_robotics

        gym.register_envs(gymnasium_robotics)
        self.init_joint_noise = init_joint_noise
        self.kettle_jitter = kettle_jitter
        self._env = gym.make(
            "FrankaKitchen-v1",
            tasks_to_complete=list(KITCHEN_SUBTASKS),
            render_mode="rgb_array",
            width=image_size,
            height=image_size,
        ).unwrapped
        vis = self._env.model.vis
        vis.quality.offsamples = 0  # no MSAA: the software renderer is ~20x faster
        vis.quality.shadowsize = 0
        self.model, self.data = self._env.model, self._env.data
        self._init_spaces(state_dim=18, env_dim=21, action_dim=9)
        self.completed: list[str] = []
        self.raw_obs: dict | None = None

    def _obs(self, raw: dict) -> dict:
        o = raw["observation"]
        self.raw_obs = {"model": self.model, "data": self.data}  # the scripted expert reads the simulator
        return self._observation(o[:18], o[18:39])

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        import mujoco

        super().reset(seed=seed)
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        self._env.reset(seed=seed)
        qpos = self.data.qpos.copy()
        qpos[:7] += self._rng.uniform(-self.init_joint_noise, self.init_joint_noise, 7)
        qpos[KETTLE_QPOS][:2] += self._rng.uniform(-self.kettle_jitter, self.kettle_jitter, 2)
        self.data.qpos[:] = qpos
        self.data.qvel[:] = 0.0
        mujoco.mj_forward(self.model, self.data)
        robot = self._env.robot_env._get_obs()  # also resets the position servo's reference to the new pose
        raw = self._env._get_obs(robot)
        self._steps = 0
        self.completed = []
        self.in_order = 0
        return self._obs(raw), {"is_success": False, "subtasks_completed": 0, "subtasks_in_order": 0}

    def step(self, action):
        raw, _, _, _, info = self._env.step(self.perturb(action, pushed_dims=7))  # pushes move the arm only
        self._steps += 1
        done_before, in_order_before = len(self.completed), self.in_order
        for name in info.get("step_task_completions", []):
            if name not in self.completed:
                self.completed.append(name)
                if self.order is not None and self.in_order < len(self.order) and self.order[self.in_order] == name:
                    self.in_order += 1  # the commanded order's next subtask
        all_done = len(self.completed) == len(KITCHEN_SUBTASKS)
        success = all_done if self.order is None else self.in_order == len(self.order)
        truncated = (not all_done) and self._steps >= self._max_episode_steps
        info = {"is_success": success, "subtasks_completed": len(self.completed), "subtasks_in_order": self.in_order}
        # Reward: subtasks newly completed this step (in the commanded order, when one is given), so an
        # episode's summed reward is its partial credit.
        credit = len(self.completed) - done_before if self.order is None else self.in_order - in_order_before
        return self._obs(raw), float(credit), all_done, truncated, info

    @property
    def unfinished_subtasks(self) -> list[str]:
        """The subtasks of this episode not done (yet)."""
        return [name for name in KITCHEN_SUBTASKS if name not in self.completed]
