"""Task strings: reading them from a dataset and mapping a batch's `task` entries to the ids a policy knows."""

import logging

import torch
from torch import Tensor

logger = logging.getLogger(__name__)


# The one task of a policy built from its config alone, with no dataset and no tasks given (LeRobot's tooling
# builds policies that way); a single-task policy runs its task whatever the env calls it (`TaskResolver`).
SINGLE_TASK = "Do the task."


def dataset_tasks(dataset_meta) -> list[str]:
    """The dataset's task strings ordered by task_index."""
    if dataset_meta.tasks is None or len(dataset_meta.tasks) == 0:
        raise ValueError(f"The dataset at {dataset_meta.root} has no tasks.")
    ordered = sorted((int(r.task_index), t) for t, r in dataset_meta.tasks.iterrows())
    return [t for _, t in ordered]


class TaskResolver:
    """Maps `batch["task"]` (a string or a list of strings) to task ids of a policy trained on `tasks`.

    A single-task policy runs its one task whatever the env calls it (logged once), so a policy trained on a
    dataset whose task string differs slightly from the env's still evaluates. A multi-task policy raises on
    an unknown task.
    """

    def __init__(self, tasks: list[str], policy_name: str, hint: str = ""):
        self.tasks = tasks
        self.policy_name = policy_name
        self.hint = hint
        self._warned = False

    def __call__(self, batch: dict, b: int, device) -> Tensor:
        tasks = batch.get("task")
        if isinstance(tasks, str):
            tasks = [tasks] * b
        if not tasks:
            tasks = [""] * b
        ids = []
        for t in tasks:
            if t in self.tasks:
                ids.append(self.tasks.index(t))
            elif len(self.tasks) == 1:
                if not self._warned:
                    logger.warning(f"Unknown task {t!r}; using the policy's only task {self.tasks[0]!r}.")
                    self._warned = True
                ids.append(0)
            else:
                raise ValueError(f"Unknown task {t!r}. This {self.policy_name} policy knows the tasks: {self.tasks}. "
                                 f"{self.hint}".rstrip())
        return torch.tensor(ids, dtype=torch.long, device=device)
