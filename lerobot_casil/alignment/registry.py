"""The aligner interface and registry: every way of finding a task's prior skills in its demonstrations.

An aligner receives one task's demonstrations at a time (`TaskEpisodes`) with that task's ordered skill texts
and returns, per episode, the K skill start frames and the (T, K) frame-by-skill scores it decided on (shown
by `casil-annotate`'s report). Aligners differ only in how they score frames against skills; the monotonic
DP (`monotonic.py`) turns scores into ordered segments for all of them.

A new aligner is a class with a `name`, an `__init__(root, features, options)` that checks the dataset has
what it needs (raising `AlignmentError` naming what is missing) without heavy work, `cache_settings` (what
besides the data and priors decides its output) and `align`, registered with `@register_aligner`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar, Protocol

import numpy as np

DEFAULT_ALIGNER = "hierarchical_hmm"  # what casil-annotate and --policy.aligner use unless told otherwise
DEFAULT_NEIGHBOURS = 5  # controller_em's nearest-neighbour refinement (0: off)
DEFAULT_CLIP_MODEL = "openai/clip-vit-base-patch32"  # the clip aligner's vision-language model


@dataclass(frozen=True)
class AlignmentOptions:
    """Settings a user can give an aligner (each aligner reads the ones it uses).

    neighbours: controller_em's nearest-neighbour refinement (0: off).
    alignment_model: the clip aligner's CLIP-style checkpoint (Hub id or local folder).
    camera: the image feature the clip aligner looks at (None: the dataset's first camera).
    text_encoder: maps annotation texts that match no prior exactly (annotations aligner; see `text.py`).
    """

    neighbours: int = DEFAULT_NEIGHBOURS
    alignment_model: str = DEFAULT_CLIP_MODEL
    camera: str | None = None
    text_encoder: str = "hashing"


@dataclass
class TaskEpisodes:
    """One task's demonstrations as an aligner sees them (episodes in dataset order)."""

    episode_ids: list[int]
    frames: list[np.ndarray]  # (T_i, D) numeric columns: state, environment state, then the action
    timestamps: list[np.ndarray]  # (T_i,) seconds
    action_dim: int  # number of trailing action columns in `frames` (0: the dataset has no action)
    env_columns: tuple[int, int] | None  # (start, stop) of the environment-state columns, if any


class Aligner(Protocol):
    name: ClassVar[str]

    def __init__(self, root: Path, features: dict, options: AlignmentOptions) -> None: ...

    def cache_settings(self, episode_ids: list[int]) -> dict:
        """JSON-able settings that, with the data and the priors, decide the output (part of the cache key)."""
        ...

    def align(self, task: TaskEpisodes, skills: list[str]) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """Per episode: the K start frames (0 = first, strictly increasing) and the (T_i, K) scores."""
        ...


class SettinglessAligner:
    """Base for an aligner that reads nothing but the numeric columns and takes no settings."""

    name: ClassVar[str]

    def __init__(self, root: Path, features: dict, options: AlignmentOptions) -> None:
        pass

    def cache_settings(self, episode_ids: list[int]) -> dict:
        return {}


ALIGNER_TYPES: dict[str, type[Aligner]] = {}


def register_aligner(cls: type[Aligner]) -> type[Aligner]:
    """Class decorator: make `cls` selectable by its `name` (`--policy.aligner`, `casil-annotate --aligner`)."""
    if cls.name in ALIGNER_TYPES and ALIGNER_TYPES[cls.name] is not cls:
        raise ValueError(f"An aligner named {cls.name!r} is already registered ({ALIGNER_TYPES[cls.name].__name__}).")
    ALIGNER_TYPES[cls.name] = cls
    return cls


def make_aligner(name: str, root: Path, features: dict, options: AlignmentOptions) -> Aligner:
    if name not in ALIGNER_TYPES:
        raise ValueError(f"Unknown aligner {name!r}; choose one of {tuple(ALIGNER_TYPES)}.")
    return ALIGNER_TYPES[name](Path(root), features, options)
