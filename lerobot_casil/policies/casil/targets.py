"""Training targets from the alignment: the active option of every dataset frame, where its skill starts and
ends, the skill-local history windows of a batch, and the termination-overshoot samples built from them.

The alignment is computed once per dataset (`lerobot_casil.alignment`); batches reach it through the `index`
column every LeRobot batch carries, so the data loader needs no extra columns.
"""

from typing import NamedTuple

import torch
from torch import Tensor, nn

from lerobot_casil.alignment import Alignment


class SkillWindows(NamedTuple):
    """A batch's aligned targets and skill-local windows (B samples, W = history_length slots each)."""

    index: Tensor  # (B,) dataset index of each sample's frame
    option: Tensor  # (B,) aligned option of the frame
    position: Tensor  # (B,) the frame's skill position k in its task's prior (= options run before it)
    task: Tensor  # (B,) task id
    start: Tensor  # (B,) first frame (frame_index) of the frame's skill
    end: Tensor  # (B,) one past its last frame
    frames: Tensor  # (B, W) frame_index of each window slot
    in_window: Tensor  # (B, W) bool: slot is a real frame of the episode (not LeRobot's padding)
    valid: Tensor  # (B, W) bool: slot is a real frame of the current skill
    steps: Tensor  # (B, W) step index inside the skill


def skill_window(frames: Tensor, start: Tensor, in_window: Tensor, max_skill_steps: int) -> tuple[Tensor, Tensor]:
    """(valid, in-skill step) of each window slot (B, W) for a skill starting at frame `start` (B,): a slot is
    valid if it is a real frame at or after the start."""
    valid = (frames >= start[:, None]) & in_window
    return valid, (frames - start[:, None]).clamp(0, max_skill_steps - 1)


class FrameTargets(nn.Module):
    """Per-frame lookup tables of an aligned dataset, indexed by LeRobot's global `index`.

    Non-persistent buffers: they follow the policy to its device but are never saved in a checkpoint.
    """

    def __init__(self, alignment: Alignment, dataset_meta, tasks: list[str], task_option_ids: Tensor):
        super().__init__()
        n = dataset_meta.total_frames
        tables = {k: torch.full((n,), -1, dtype=torch.long) for k in ("option", "position", "start", "end", "task", "frame")}
        from_index = dict(
            zip(dataset_meta.episodes["episode_index"], dataset_meta.episodes["dataset_from_index"], strict=True)
        )
        for ep, starts in alignment.starts.items():
            t_id = tasks.index(alignment.tasks[ep])
            length = alignment.lengths[ep]
            bounds = [*starts, length]
            base = int(from_index[ep])
            for k in range(len(starts)):
                sl = slice(base + bounds[k], base + bounds[k + 1])
                tables["option"][sl] = int(task_option_ids[t_id, k])
                tables["position"][sl] = k
                tables["start"][sl] = bounds[k]
                tables["end"][sl] = bounds[k + 1]
            tables["task"][base : base + length] = t_id
            tables["frame"][base : base + length] = torch.arange(length)
        for k, v in tables.items():
            self.register_buffer(k, v, persistent=False)

    def windows(self, index: Tensor, in_window: Tensor, offsets: Tensor, max_skill_steps: int) -> SkillWindows:
        """The targets of a batch's frames (`index` (B,)) and their windows (`offsets` (W,): 1-W, ..., 0)."""
        if int(index.max()) >= self.option.shape[0] or int(self.option[index].min()) < 0:
            raise RuntimeError("Batch frames are missing from the alignment (was the dataset changed?).")
        start = self.start[index]
        frames = self.frame[index][:, None] + offsets  # (B, W) frame_index of each window slot
        valid, steps = skill_window(frames, start, in_window, max_skill_steps)
        return SkillWindows(index, self.option[index], self.position[index], self.task[index], start,
                            self.end[index], frames, in_window, valid, steps)

    def overshoot(self, w: SkillWindows, option_vec: Tensor, option_emb: Tensor, overshoot_frames: int,
                  max_skill_steps: int, share: float = 0.5) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """Low-level conditioning with termination targets past a skill's end.

        At run time a skill runs until the low level predicts (almost) no steps left. In the states just past
        its end (which the demos label with the next skill) the low level was never trained, so there its
        remaining-steps prediction is arbitrary, and a skill that misses its end wanders until the
        `max_duration_factor` safety net. So, for a `share` of the samples whose frame lies within the first
        `overshoot_frames` frames of a skill after the first, the low level is conditioned on the *previous*
        skill instead, over a window that runs from that skill's start past its end: it learns "0 steps left"
        on the frames past the end (and that skill's actions on the frames before it).
        Returns (option vectors (B, d), skill end (B,), valid (B, W), in-skill steps (B, W)) for the low level.
        """
        into_skill = w.frames[:, -1] - w.start  # frames since the current skill started
        pick = (w.position > 0) & (into_skill < overshoot_frames)
        pick &= torch.rand(into_skill.shape[0], device=into_skill.device) < share
        if not bool(pick.any()):
            return option_vec, w.end, w.valid, w.steps
        prev = (w.index - into_skill - 1).clamp(min=0)  # the previous skill's last frame (same episode where picked)
        option_vec = torch.where(pick[:, None], option_emb[self.option[prev]], option_vec)
        start = torch.where(pick, self.start[prev], w.start)
        valid, steps = skill_window(w.frames, start, w.in_window, max_skill_steps)
        return option_vec, torch.where(pick, w.start, w.end), valid, steps
