"""The task input of the baselines (BC, H-BC): what a user gives every method, the goal text.

    task string ──(text encoder: once per task, stored in the checkpoint)──► text vector ──GLU──► goal token (d)

With ``task_conditioning="text"`` (the default) a task string is an input like any other: the policy reads its
embedding by the same text encoder CasIL uses for its goal text, so a task never seen in training (a new
order of known skills, a paraphrase) is embedded when it first shows up and runs, instead of being an error.
``"embedding"`` is the classic learned table, one free vector per training task: it can only run the tasks it
was trained on (a single-task policy runs its one task whatever the env calls it).
"""

from __future__ import annotations

import logging

import torch
from torch import Tensor, nn

from lerobot_casil.policies.common.encoders import GLU
from lerobot_casil.policies.common.tasks import TaskResolver
from lerobot_casil.text import embed_texts

logger = logging.getLogger(__name__)

TASK_CONDITIONINGS = ("text", "embedding")


class GoalConditioning(nn.Module):
    """Maps a batch's `task` strings to (B, d) goal tokens (see the module docstring for the two modes).

    `config` holds `tasks`, `task_conditioning`, `text_encoder` and `text_feature_dim` (see
    `TaskConditionedConfig`). In text mode the training tasks' vectors are a persistent buffer, so a checkpoint
    runs its known tasks with no text model; an unknown task is embedded once with `text_encoder` and kept in
    memory (not in the checkpoint).
    """

    def __init__(self, config, d: int, policy_name: str):
        super().__init__()
        self.config = config
        self.mode = config.task_conditioning
        if self.mode == "embedding":
            self.table = nn.Embedding(len(config.tasks), d)
            self._task_ids = TaskResolver(config.tasks, policy_name)
            return
        if config.text_feature_dim <= 0:  # a new policy: embed its tasks now (a checkpoint's come from its weights)
            texts = embed_texts(list(config.tasks), config.text_encoder)
            config.text_feature_dim = int(texts.shape[1])
        else:
            texts = torch.zeros(len(config.tasks), config.text_feature_dim)
        self.register_buffer("task_text_emb", texts)
        self.proj = GLU(config.text_feature_dim, d)
        self._unseen: dict[str, Tensor] = {}

    def text_vectors(self, tasks: list[str]) -> Tensor:
        """(len(tasks), text_feature_dim) text embeddings: the stored one of a training task, else embedded now."""
        known = {t: i for i, t in enumerate(self.config.tasks)}
        new = [t for t in dict.fromkeys(tasks) if t not in known and t not in self._unseen]
        if new:
            logger.info(f"Tasks not seen in training, conditioned on their text embedding ({self.config.text_encoder}):"
                        f" {new}")
            emb = embed_texts(new, self.config.text_encoder)
            if emb.shape[1] != self.task_text_emb.shape[1]:
                raise ValueError(f"The text encoder {self.config.text_encoder!r} gives {emb.shape[1]}-d embeddings; "
                                 f"this policy was trained on {self.task_text_emb.shape[1]}-d ones.")
            self._unseen.update(zip(new, emb.to(self.task_text_emb), strict=True))
        return torch.stack([self.task_text_emb[known[t]] if t in known else self._unseen[t] for t in tasks])

    def forward(self, batch: dict, b: int, device) -> Tensor:
        """(B, d) goal token of each sample's task (`batch["task"]`: a string or B strings)."""
        if self.mode == "embedding":
            return self.table(self._task_ids(batch, b, device))
        tasks = batch.get("task")
        if not tasks:
            if len(self.config.tasks) != 1:
                raise ValueError(f"The batch has no 'task' string; this policy was trained on several tasks "
                                 f"{self.config.tasks} and needs to be told which one to run.")
            tasks = self.config.tasks[0]
        if isinstance(tasks, str):
            tasks = [tasks] * b
        # A batch holds few distinct tasks: project each once, then gather (this runs every training step).
        distinct = list(dict.fromkeys(tasks))
        goals = self.proj(self.text_vectors(distinct).to(device))
        row = {t: i for i, t in enumerate(distinct)}
        return goals[torch.tensor([row[t] for t in tasks], device=device)]


# Checkpoints written before the goal-text input have no `task_conditioning` in config.json: they were trained
# with the learned table, which they kept as the policy's `task_emb`.
LEGACY_FIELD_VALUES = {"task_conditioning": "embedding"}


def rename_legacy_task_table(state_dict: dict, prefix: str, *_) -> None:
    """A load_state_dict pre-hook for BC / H-BC: an older checkpoint's `task_emb.weight` is `goal.table.weight`."""
    old = prefix + "task_emb.weight"
    if old in state_dict:
        state_dict[prefix + "goal.table.weight"] = state_dict.pop(old)
