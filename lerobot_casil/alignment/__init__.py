"""Alignment: where each prior skill starts in each training episode, computed once and cached.

`align_dataset` reads a LeRobotDataset (its numeric columns; its images for "clip"; its subtask rows for
"annotations"), runs the chosen aligner per task and returns an `Alignment` (per-episode skill start frames).

Modules: `registry` (the `Aligner` interface), `monotonic` (the ordered-segmentation DP they all share), one
module per aligner (`hierarchical_hmm` (the default), `controller_em`, `hmm`, `uniform`, `vision_language` for "clip", `annotations`),
`episodes` (reading the data), `cache`, `dataset` (`align_dataset`), `subtasks` (LeRobot subtask rows),
`scoring` (against a scripted expert's true phases) and `report` (casil-annotate's plots and tables).
"""

# Importing the aligner modules registers them, in this order (the order of ALIGNERS and of CLI choices).
from . import hierarchical_hmm, controller_em, hmm, uniform, vision_language, annotations  # noqa: F401, I001
from .dataset import align_dataset
from .episodes import ALIGNMENT_COLUMNS, load_episode_arrays
from .monotonic import AlignmentError, monotonic_align, starts_to_labels
from .registry import (
    ALIGNER_TYPES,
    DEFAULT_ALIGNER,
    DEFAULT_CLIP_MODEL,
    DEFAULT_NEIGHBOURS,
    Aligner,
    AlignmentOptions,
    TaskEpisodes,
    make_aligner,
    register_aligner,
)
from .result import Alignment

ALIGNERS = tuple(ALIGNER_TYPES)  # the built-in aligners; ALIGNER_TYPES also holds any registered later

__all__ = [
    "ALIGNERS",
    "ALIGNER_TYPES",
    "ALIGNMENT_COLUMNS",
    "DEFAULT_ALIGNER",
    "DEFAULT_CLIP_MODEL",
    "DEFAULT_NEIGHBOURS",
    "Aligner",
    "Alignment",
    "AlignmentError",
    "AlignmentOptions",
    "TaskEpisodes",
    "align_dataset",
    "load_episode_arrays",
    "make_aligner",
    "monotonic_align",
    "register_aligner",
    "starts_to_labels",
]
