"""What the benchmark envs share: LeRobot-style observation spaces, evaluation perturbations, rendering."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

OBS_TYPES = ("state", "pixels_agent_pos", "pixels_robot_state")
PIXEL_OBS_TYPES = ("pixels_agent_pos", "pixels_robot_state")


class BenchmarkEnv(gym.Env):
    """Base of the kitchen, Fetch and maze envs.

    Subclasses set `self._env` (the wrapped gymnasium-robotics env, rendering `rgb_array` at `image_size`)
    and call `_init_spaces`. Observations are ``agent_pos`` and ``environment_state``, plus ``pixels`` with
    ``obs_type="pixels_agent_pos"``. `perturb` applies the evaluation perturbations to an action.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 25}

    def __init__(self, task: str, obs_type: str, image_size: int, render_mode: str | None, max_episode_steps: int,
                 action_noise: float, push_prob: float):
        if obs_type not in OBS_TYPES:
            raise ValueError(f"obs_type must be one of {OBS_TYPES}, got {obs_type!r}")
        if max_episode_steps < 1:
            raise ValueError(f"max_episode_steps must be >= 1, got {max_episode_steps}")
        self.task = task
        self.task_description = task  # the goal text LeRobot's eval loop reads
        self.obs_type = obs_type
        self.image_size = image_size
        self.render_mode = render_mode
        self._max_episode_steps = max_episode_steps
        self.action_noise = action_noise
        self.push_prob = push_prob
        self._rng = np.random.default_rng()
        self._steps = 0

    def _init_spaces(self, state_dim: int, env_dim: int, action_dim: int) -> None:
        obs_spaces = {"agent_pos": spaces.Box(-np.inf, np.inf, (state_dim,), np.float32)}
        if self.obs_type != "pixels_robot_state":
            obs_spaces["environment_state"] = spaces.Box(-np.inf, np.inf, (env_dim,), np.float32)
        if self.obs_type in PIXEL_OBS_TYPES:
            obs_spaces["pixels"] = spaces.Box(0, 255, (self.image_size, self.image_size, 3), np.uint8)
        self.observation_space = spaces.Dict(obs_spaces)
        self.action_space = spaces.Box(-1.0, 1.0, (action_dim,), np.float32)

    def _observation(self, agent_pos: np.ndarray, environment_state: np.ndarray) -> dict:
        out = {"agent_pos": agent_pos.astype(np.float32)}
        if self.obs_type != "pixels_robot_state":
            out["environment_state"] = environment_state.astype(np.float32)
        if self.obs_type in PIXEL_OBS_TYPES:
            out["pixels"] = self.render()
        return out

    def perturb(self, action, pushed_dims: int) -> np.ndarray:
        """The action actually applied: with probability `push_prob` its first `pushed_dims` entries are
        replaced by a random full-range command (a push), then Gaussian `action_noise` is added; clipped."""
        action = np.array(action, dtype=np.float64).reshape(self.action_space.shape)
        if self.push_prob > 0 and self._rng.random() < self.push_prob:
            action[:pushed_dims] = self._rng.uniform(-1, 1, pushed_dims)
        if self.action_noise > 0:
            action = action + self._rng.normal(0, self.action_noise, action.shape)
        return np.clip(action, -1.0, 1.0)

    def render(self):
        return np.ascontiguousarray(self._env.render())  # MuJoCo returns a flipped (negatively strided) view

    def close(self):
        self._env.close()
