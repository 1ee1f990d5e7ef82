"""Pre/post-processing for CasIL: LeRobot's standard rename -> batch -> device -> normalize pipeline and its inverse.

The task string (`batch["task"]`) passes through untouched as complementary data: CasIL maps it to its stored
goal embedding itself, so no tokenizer step is needed.
"""

from typing import Any

import torch
from lerobot.processor import PolicyAction, PolicyProcessorPipeline, make_default_pre_post_processors

from .configuration_casil import CasILConfig


def make_casil_pre_post_processors(
    config: CasILConfig,
    dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None,
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
    PolicyProcessorPipeline[PolicyAction, PolicyAction],
]:
    return make_default_pre_post_processors(config, dataset_stats, normalizer_device=config.device)
