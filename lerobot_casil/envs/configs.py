"""LeRobot `EnvConfig` registrations for the benchmark envs (`lerobot-eval --env.type=casil_fetch`)."""

from __future__ import annotations

from dataclasses import dataclass, field

import gymnasium as gym
from lerobot.configs import FeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig
from lerobot.utils.constants import ACTION, OBS_ENV_STATE, OBS_IMAGE, OBS_STATE


def _vector_env(make_one, n_envs: int, use_async_envs: bool) -> gym.vector.VectorEnv:
    from gymnasium.vector import AutoresetMode

    if use_async_envs and n_envs > 1:
        return gym.vector.AsyncVectorEnv(
            [make_one] * n_envs, autoreset_mode=AutoresetMode.SAME_STEP, context="forkserver"
        )
    return gym.vector.SyncVectorEnv([make_one] * n_envs, autoreset_mode=AutoresetMode.SAME_STEP)


@EnvConfig.register_subclass("casil_fetch")
@dataclass
class CasILFetchEnv(EnvConfig):
    """Fetch pick-and-place with four skills (see lerobot_casil/envs/fetch.py).

    Args:
        obs_type: "state" (agent_pos + environment_state) or "pixels_agent_pos" (adds a camera image).
        image_size: square camera image size in pixels (image mode only).
        episode_length: step limit of one episode (25 Hz).
        hold_steps: consecutive steps the block must stay at the target for success.
        action_noise: std of Gaussian noise added to every action (evaluation perturbation).
        push_prob: per-step probability of a random push (evaluation perturbation).
    """

    task: str | None = "FetchPickPlace-v0"
    fps: int = 25
    obs_type: str = "state"
    image_size: int = 96
    episode_length: int = 50
    hold_steps: int = 10
    action_noise: float = 0.0
    push_prob: float = 0.0
    render_mode: str = "rgb_array"
    features: dict[str, PolicyFeature] = field(
        default_factory=lambda: {
            ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(4,)),
            "agent_pos": PolicyFeature(type=FeatureType.STATE, shape=(10,)),
            "environment_state": PolicyFeature(type=FeatureType.ENV, shape=(18,)),
        }
    )
    features_map: dict[str, str] = field(
        default_factory=lambda: {
            ACTION: ACTION,
            "agent_pos": OBS_STATE,
            "environment_state": OBS_ENV_STATE,
            "pixels": OBS_IMAGE,
        }
    )

    def __post_init__(self):
        if self.obs_type not in ("state", "pixels_agent_pos"):
            raise ValueError(f"obs_type must be 'state' or 'pixels_agent_pos', got {self.obs_type!r}")
        if self.obs_type == "pixels_agent_pos":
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
            "hold_steps": self.hold_steps,
            "action_noise": self.action_noise,
            "push_prob": self.push_prob,
        }

    def make_one(self) -> gym.Env:
        from lerobot_casil.envs.fetch import FetchPickPlaceEnv

        return FetchPickPlaceEnv(**self.gym_kwargs)

    def create_envs(self, n_envs: int, use_async_envs: bool = False):
        return {self.type: {0: _vector_env(self.make_one, n_envs, use_async_envs)}}
