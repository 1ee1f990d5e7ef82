"""LeRobot `EnvConfig` registrations for the benchmark envs.

`lerobot-eval --env.type=casil_kitchen`, `casil_fetch` or `casil_maze`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import gymnasium as gym
from lerobot.configs import FeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig
from lerobot.utils.constants import ACTION, OBS_ENV_STATE, OBS_IMAGE, OBS_STATE

from lerobot_casil.bench.envs.base import OBS_TYPES, PIXEL_OBS_TYPES


def _vector_env(make_one, n_envs: int, use_async_envs: bool) -> gym.vector.VectorEnv:
    """`n_envs` copies of the env, each wrapped in LeRobot's `FreezeAfterEpisodeEnd` as LeRobot's own envs are:
    `lerobot-eval` steps a batch until its last episode ends and sums each episode's rewards one step past its
    end, so an unfrozen sub-env would add the first reward of a new, discarded episode (and cost its
    simulation) whenever `--eval.batch_size` > 1."""
    from gymnasium.vector import AutoresetMode
    from lerobot.envs.utils import freeze_after_episode_end

    env_fns = [freeze_after_episode_end(make_one)] * n_envs
    if use_async_envs and n_envs > 1:
        return gym.vector.AsyncVectorEnv(env_fns, autoreset_mode=AutoresetMode.SAME_STEP, context="forkserver")
    return gym.vector.SyncVectorEnv(env_fns, autoreset_mode=AutoresetMode.SAME_STEP)


def _features(action_dim: int, state_dim: int, env_dim: int) -> dict[str, PolicyFeature]:
    return {
        ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(action_dim,)),
        "agent_pos": PolicyFeature(type=FeatureType.STATE, shape=(state_dim,)),
        "environment_state": PolicyFeature(type=FeatureType.ENV, shape=(env_dim,)),
    }


@dataclass
class _CasILEnvConfig(EnvConfig):
    """What the benchmark envs share: observation modes, perturbations, LeRobot feature names, vector envs.

    Args:
        obs_type: "state" (agent_pos + environment_state), "pixels_agent_pos" (adds a camera image) or
            "pixels_robot_state" (the camera and agent_pos only: no object state, like a real robot's data).
        image_size: square camera image size in pixels (image mode only).
        episode_length: step limit of one episode.
        action_noise: std of Gaussian noise added to every action (evaluation perturbation).
        push_prob: per-step probability of a random push (evaluation perturbation).
    """

    obs_type: str = "state"
    image_size: int = 96
    episode_length: int = 50
    action_noise: float = 0.0
    push_prob: float = 0.0
    render_mode: str = "rgb_array"
    features_map: dict[str, str] = field(
        default_factory=lambda: {
            ACTION: ACTION,
            "agent_pos": OBS_STATE,
            "environment_state": OBS_ENV_STATE,
            "pixels": OBS_IMAGE,
        }
    )

    def __post_init__(self):
        if self.obs_type not in OBS_TYPES:
            raise ValueError(f"obs_type must be one of {OBS_TYPES}, got {self.obs_type!r}")
        if self.episode_length < 1:
            raise ValueError(f"episode_length must be >= 1, got {self.episode_length}")
        if self.action_noise < 0 or not 0 <= self.push_prob <= 1:
            raise ValueError("action_noise must be >= 0 and push_prob in [0, 1].")
        if self.obs_type == "pixels_robot_state":
            self.features.pop("environment_state", None)
        if self.obs_type in PIXEL_OBS_TYPES:
            self.features["pixels"] = PolicyFeature(
                type=FeatureType.VISUAL, shape=(self.image_size, self.image_size, 3)
            )

    @property
    def gym_kwargs(self) -> dict:
        return {
            "obs_type": self.obs_type,
            "image_size": self.image_size,
            "render_mode": self.render_mode,
            "max_episode_steps": self.episode_length,
            "action_noise": self.action_noise,
            "push_prob": self.push_prob,
        }

    def make_one(self) -> gym.Env:
        raise NotImplementedError

    def create_envs(self, n_envs: int, use_async_envs: bool = False):
        return {self.type: {0: _vector_env(self.make_one, n_envs, use_async_envs)}}


@EnvConfig.register_subclass("casil_fetch")
@dataclass
class CasILFetchEnv(_CasILEnvConfig):
    """Fetch pick-and-place with four skills, 25 Hz (see lerobot_casil/bench/envs/fetch.py).

    Args:
        hold_steps: consecutive steps the block must stay at the target for success.
        (obs_type, image_size, episode_length, action_noise, push_prob: see `_CasILEnvConfig`.)
    """

    task: str | None = "FetchPickPlace-v0"
    fps: int = 25
    episode_length: int = 50
    hold_steps: int = 10
    features: dict[str, PolicyFeature] = field(default_factory=lambda: _features(4, 10, 18))

    @property
    def gym_kwargs(self) -> dict:
        return {**super().gym_kwargs, "hold_steps": self.hold_steps}

    def make_one(self) -> gym.Env:
        from lerobot_casil.bench.envs.fetch import FetchPickPlaceEnv

        return FetchPickPlaceEnv(**self.gym_kwargs)


@EnvConfig.register_subclass("casil_maze")
@dataclass
class CasILMazeEnv(_CasILEnvConfig):
    """Point-maze tour of four rooms in order, one skill per leg, 50 Hz (see lerobot_casil/bench/envs/maze.py).

    Args:
        action_repeat: simulator steps (10 ms each) per env step.
        reach_radius: distance at which the next landmark counts as visited.
        landmark_jitter: largest x/y offset of a landmark from its cell's centre.
        (obs_type, image_size, episode_length, action_noise, push_prob: see `_CasILEnvConfig`.)
    """

    task: str | None = "MazeTour-v0"
    fps: int = 50
    episode_length: int = 500
    action_repeat: int = 2
    reach_radius: float = 0.45
    landmark_jitter: float = 0.25
    features: dict[str, PolicyFeature] = field(default_factory=lambda: _features(2, 4, 8))

    @property
    def gym_kwargs(self) -> dict:
        return {
            **super().gym_kwargs,
            "action_repeat": self.action_repeat,
            "reach_radius": self.reach_radius,
            "landmark_jitter": self.landmark_jitter,
        }

    def make_one(self) -> gym.Env:
        from lerobot_casil.bench.envs.maze import MazeTourEnv

        return MazeTourEnv(**self.gym_kwargs)


@EnvConfig.register_subclass("casil_kitchen")
@dataclass
class CasILKitchenEnv(_CasILEnvConfig):
    """Franka kitchen, four subtasks in order (microwave, kettle, light switch, slide cabinet), 12.5 Hz
    (see lerobot_casil/bench/envs/kitchen.py).

    Args:
        init_joint_noise: largest perturbation of each arm joint at reset (rad).
        kettle_jitter: largest x/y shift of the kettle at reset (m).
        order: the subtasks' commanded order as digits (0 microwave, 1 kettle, 2 light switch, 3 slide
            cabinet), e.g. "2013": the env's task string (the goal text a policy reads) says that order, the
            reward and `info["subtasks_in_order"]` count only subtasks done in it, and success is all four in
            it. Empty (default): the prior's order 0123 as the task, any order credited. Orders other than 0123
            take longer: raise `episode_length` to about 360.
        (obs_type, image_size, episode_length, action_noise, push_prob: see `_CasILEnvConfig`.)
    """

    task: str | None = "KitchenMKLS-v0"
    fps: int = 12
    episode_length: int = 280
    init_joint_noise: float = 0.03
    kettle_jitter: float = 0.02
    order: str = ""
    features: dict[str, PolicyFeature] = field(default_factory=lambda: _features(9, 18, 21))

    def __post_init__(self):
        super().__post_init__()
        self.order = str(self.order)
        if self.order.isdigit() and sorted(self.order) != list("0123"):
            # draccus reads a command-line value as YAML 1.1, where digits with a leading 0 are an octal number:
            # `--env.order=0213` arrives as "139". Orders are digits 0-3, so the octal spelling gives it back.
            as_octal = format(int(self.order), "o").zfill(4)
            if sorted(as_octal) == list("0123"):
                self.order = as_octal
        if self.order and sorted(self.order) != list("0123"):
            raise ValueError(f"order lists each subtask digit 0-3 once (e.g. '2013'), got {self.order!r}")

    @property
    def gym_kwargs(self) -> dict:
        return {
            **super().gym_kwargs,
            "init_joint_noise": self.init_joint_noise,
            "kettle_jitter": self.kettle_jitter,
            "order": [int(c) for c in self.order] if self.order else None,
        }

    def make_one(self) -> gym.Env:
        from lerobot_casil.bench.envs.kitchen import KitchenEnv

        return KitchenEnv(**self.gym_kwargs)
