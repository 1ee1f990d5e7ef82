"""Fetch pick-and-place as a LeRobot-style env: reach above the block, grasp it, carry it, hold it at the target.

Wraps gymnasium-robotics `FetchPickAndPlace-v4` (25 Hz, 4-D actions: end-effector xyz velocity and gripper).
Observations follow LeRobot's conventions:
- ``agent_pos`` (10): gripper position (3), finger widths (2), gripper linear velocity (3), finger velocities (2);
- ``environment_state`` (18): block position (3), block minus gripper (3), block rotation (3), block linear and
  angular velocity (6), target position (3);
- ``pixels`` (H, W, 3 uint8), only with ``obs_type="pixels_agent_pos"``.

The episode ends (terminated) once the block has stayed at the target for `hold_steps` consecutive steps;
``info["is_success"]`` is True from then on. Otherwise it is truncated after `max_episode_steps`.
Fetch randomises the block and target positions from the reset seed (redrawn while the block starts within
10 cm of the target, so every episode needs all four skills). Optional perturbations for evaluation:
Gaussian action noise (`action_noise`) and random pushes (`push_prob`: per step, the commanded motion is
replaced by a random full-speed one).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from lerobot_casil.bench.envs.base import BenchmarkEnv

MIN_START_DISTANCE = 0.1  # metres between block and target at reset
FETCH_TASK = "Pick up the block and place it at the target."
FETCH_PRIORS = [
    "Move the gripper above the block.",
    "Lower the gripper and grasp the block.",
    "Carry the block to the target.",
    "Hold the block at the target.",
]


def split_fetch_obs(obs: dict) -> tuple[np.ndarray, np.ndarray]:
    o = obs["observation"]
    agent = np.concatenate([o[0:3], o[9:11], o[20:23], o[23:25]])
    env_state = np.concatenate([o[3:6], o[6:9], o[11:14], o[14:17], o[17:20], obs["desired_goal"]])
    return agent.astype(np.float32), env_state.astype(np.float32)


class FetchPickPlaceEnv(BenchmarkEnv):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 25}

    def __init__(
        self,
        obs_type: str = "state",
        image_size: int = 96,
        render_mode: str | None = "rgb_array",
        max_episode_steps: int = 50,
        hold_steps: int = 10,
        action_noise: float = 0.0,
        push_prob: float = 0.0,
    ):
        super().__init__(FETCH_TASK, obs_type, image_size, render_mode, max_episode_steps, action_noise, push_prob)
        import gymnasium_robotics

        gym.register_envs(gymnasium_robotics)
        self.hold_steps = hold_steps
        self._env = gym.make(
            "FetchPickAndPlace-v4", render_mode="rgb_array", width=image_size, height=image_size
        ).unwrapped
        self._init_spaces(state_dim=10, env_dim=18, action_dim=4)
        self._held = 0
        self.raw_obs: dict | None = None  # the wrapped env's own observation, for scripted experts

    def _obs(self, raw: dict) -> dict:
        self.raw_obs = raw
        agent, env_state = split_fetch_obs(raw)
        return self._observation(agent, env_state)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self._rng = np.random.default_rng(seed + 1_000_003)
        raw, _ = self._env.reset(seed=seed)
        # Fetch sometimes puts the target (almost) where the block already is: a "task" needing no skill.
        # Redraw, deterministically from the seed, until the block must really be moved.
        redraw = 0
        while np.linalg.norm(raw["achieved_goal"] - raw["desired_goal"]) < MIN_START_DISTANCE:
            redraw += 1
            raw, _ = self._env.reset(seed=None if seed is None else seed + 7919 * redraw)
        self._steps = 0
        self._held = 0
        return self._obs(raw), {"is_success": False}

    def step(self, action):
        raw, reward, _, _, info = self._env.step(self.perturb(action, pushed_dims=3))  # pushes move the gripper
        self._steps += 1
        at_goal = bool(info.get("is_success", 0.0))
        self._held = self._held + 1 if at_goal else 0
        success = self._held >= self.hold_steps
        truncated = (not success) and self._steps >= self._max_episode_steps
        return self._obs(raw), float(reward), success, truncated, {"is_success": success}
