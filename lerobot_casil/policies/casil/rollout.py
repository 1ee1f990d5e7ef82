"""What CasIL remembers between `select_action` calls, and the run-time steering commands that change it.

At each step every env of the batch either continues its active skill (the low level acts on that skill's
history) or, when the skill has ended, asks the cognition generator (or a commanded skill) for the next one.
A skill ends when the low level predicts fewer steps left than `termination_threshold` or than
`termination_fraction` of the skill's predicted length (steps run + steps left), whichever is more, or when it has
run `max_duration_factor` times the duration the generator predicted for it. Between the two, the generator's
duration H can be the plan and the steps-left head its correction (`stall_patience`, off by default): a skill that
has run H steps goes on only while the head's estimate still falls, i.e. while the skill still makes progress
towards its end state; once the estimate has not reached a new low for `stall_patience` x H steps, the skill has
stalled short of its end state (e.g. a push that no longer moves the object) and the next one starts.
With `recognise_when_lost`, a skill that overran, and the last skill of the chain once the low level says it is
over while the episode goes on, hand the next choice to the generator with the chain hidden: it picks the skill
from the observations and the goal alone, since the state is not the one the chain assumes. The slot it picks and
every later slot of the prior are to do again (`reopen`), so a skill whose effect was undone, and the ones after
it, are run again.
"""

from dataclasses import dataclass
from typing import Literal

import torch
from torch import Tensor

from lerobot_casil.policies.casil.cognition import DONE, TO_DO, mark_run


@dataclass
class SkillCommand:
    """A steering command: run `skills` (texts or 0-based prior indices) at once (`"now"`: the active skill is
    cut short, then the generator takes over again) or at the next skill boundaries, in order (`"order"`: an
    empty list hands control back to the generator). `env_index` None: every env of the batch."""

    kind: Literal["now", "order"]
    skills: list[int | str]
    env_index: int | None = None


@dataclass
class RolloutState:
    """One row per environment."""

    option: Tensor  # (B,) active option id
    chain: Tensor  # (B,) number of skills started so far (the option chain's length)
    executed: Tensor  # (B, L >= max(chain)) the option ids started so far, in order (the option chain)
    status: Tensor  # (B, K) TO_DO / DONE of each slot of the task's prior after the chain (padding: DONE)
    elapsed: Tensor  # (B,) steps spent in the active skill
    duration: Tensor  # (B,) the generator's predicted duration H of the active skill
    need_new: Tensor  # (B,) bool: call the generator before the next action
    history: Tensor  # (B, W, d) encoded observations of the active skill, or of the episode without the
    # skill-local reset (right-aligned)
    history_len: Tensor  # (B,) valid entries at the right end of `history`
    task: Tensor  # (B,) task id
    option_emb: Tensor  # (V, d) option embeddings (recomputed only when the weights change)
    commanded: list[list[int]]  # per env: option ids to run next, in order, instead of the generator's choice
    first: Tensor  # (B, d) the low level's first token (option + goal) of the active skill, set at its start
    slot_age: Tensor  # (W,) how many steps before the newest slot each history slot is: W-1, ..., 0
    lost: Tensor  # (B,) bool: the skill just ended by overrunning or with the chain used up (`skill_ended`; only
    # with recognise_when_lost)
    lowest_remaining: Tensor  # (B,) the fewest steps left the low level has predicted in the active skill
    lowest_at: Tensor  # (B,) the in-skill step (`elapsed`) of that prediction

    @classmethod
    def start(cls, task: Tensor, window: int, dim: int, option_emb: Tensor, slot_valid: Tensor,
              commanded: list[list[int]]) -> "RolloutState":
        """The state at an episode's first step: no skill yet, so every env asks for one."""
        b, dev = task.shape[0], task.device
        zeros = torch.zeros(b, dtype=torch.long, device=dev)
        return cls(
            option=zeros.clone(),
            chain=zeros.clone(),
            executed=torch.zeros_like(slot_valid, dtype=torch.long),
            status=torch.where(slot_valid, TO_DO, DONE),  # padding slots of shorter priors count as done
            elapsed=zeros.clone(),
            duration=torch.ones(b, device=dev),
            need_new=torch.ones(b, dtype=torch.bool, device=dev),
            history=torch.zeros(b, window, dim, device=dev),
            history_len=zeros.clone(),
            task=task,
            option_emb=option_emb,
            commanded=commanded,
            first=torch.zeros(b, dim, device=dev),
            slot_age=torch.arange(window - 1, -1, -1, device=dev),
            lost=torch.zeros(b, dtype=torch.bool, device=dev),
            lowest_remaining=torch.full((b,), float("inf"), device=dev),
            lowest_at=zeros.clone(),
        )

    def begin_skills(self, rows: Tensor, keep_history: bool = False) -> None:
        """Reset the per-skill counters of the envs `rows` (B,) bool, whose new skill starts at this step, and
        their history unless `keep_history` (a window that runs across skill switches)."""
        self.elapsed = torch.where(rows, 0, self.elapsed)
        if not keep_history:
            self.history_len = torch.where(rows, 0, self.history_len)
        self.lowest_remaining = torch.where(rows, float("inf"), self.lowest_remaining)
        self.lowest_at = torch.where(rows, 0, self.lowest_at)

    def apply(self, command: SkillCommand, resolve) -> None:
        """Apply one command; `resolve(task id, skill)` gives the option id (and raises for an unknown skill,
        before anything changes)."""
        rows = range(len(self.commanded)) if command.env_index is None else [command.env_index]
        resolved = {i: [resolve(int(self.task[i]), x) for x in command.skills] for i in rows}  # may raise
        for i, ids in resolved.items():
            if command.kind == "now":
                self.commanded[i] = ids + self.commanded[i]
                self.need_new[i] = True
            else:
                self.commanded[i] = ids

    def pop_commanded(self, rows: list[int], chosen: Tensor) -> Tensor:
        """`chosen` (the generator's options for `rows`) with each row's next commanded skill, if any, instead."""
        for j, i in enumerate(rows):
            if self.commanded[i]:
                chosen[j] = self.commanded[i].pop(0)
        return chosen

    def record(self, rows: Tensor, chosen: Tensor, slot_options: Tensor, slot_valid: Tensor) -> None:
        """Append the options `chosen` (started now) to the chains of `rows` and mark their slots of the prior
        (`slot_options`, `slot_valid`: (len(rows), K) of the rows' tasks) done."""
        if int(self.chain.max()) >= self.executed.shape[1]:  # commanded detours can make a chain longer than K
            self.executed = torch.cat([self.executed, torch.zeros_like(self.executed)], dim=1)
        self.executed[rows, self.chain[rows]] = chosen
        self.chain[rows] += 1
        ran = torch.ones_like(chosen, dtype=torch.bool)
        self.status[rows] = mark_run(self.status[rows], slot_options, slot_valid, chosen, ran)

    def skill_ended(self, remaining: Tensor, threshold: float, fraction: float, max_duration_factor: float,
                    recognise_when_lost: bool = False, stall_patience: float = 0.0) -> Tensor:
        """(B,) bool: the active skill is over and another one follows (a slot of the prior still to do, or a
        commanded skill). With `recognise_when_lost` also when the skill overran (or stalled), or when it is the
        last one and the low level says it is over; `lost` then marks these for the next decision. `remaining`
        (B,): the low level's predicted steps left, after `elapsed` steps run. `stall_patience` > 0: a skill
        past its predicted duration also ends once `remaining` has not reached a new low for that fraction of
        the duration (at least one step)."""
        has_next = (self.status == TO_DO).any(1)
        if any(self.commanded):  # commanded skills may go beyond the prior's K
            has_next = has_next | torch.tensor([bool(q) for q in self.commanded], device=remaining.device)
        limit = torch.clamp(fraction * (self.elapsed + remaining), min=threshold)
        over = remaining < limit
        overran = self.elapsed >= max_duration_factor * self.duration
        if stall_patience > 0:
            # A new low of the estimate is progress; the minimum, unlike the latest value, is not fooled by the
            # head's step-to-step noise.
            lower = remaining < self.lowest_remaining
            self.lowest_remaining = torch.where(lower, remaining, self.lowest_remaining)
            self.lowest_at = torch.where(lower, self.elapsed, self.lowest_at)
            patience = torch.clamp(stall_patience * self.duration, min=1.0)
            stalled = (self.elapsed >= self.duration) & (self.elapsed - self.lowest_at >= patience)
            overran = overran | stalled
        ended = has_next & (over | overran)
        if not recognise_when_lost:
            self.lost.zero_()  # (in place: this runs at every step)
            return ended
        self.lost = overran | (over & ~has_next)
        return ended | self.lost

    def reopen(self, rows: Tensor, slots: Tensor, slot_valid: Tensor) -> None:
        """Mark slot `slots[j]` of row `rows[j]`'s prior and every later valid slot to do again (`slot_valid`:
        (len(rows), K)). The chain of options run so far is kept: it is what happened."""
        k = torch.arange(self.status.shape[1], device=rows.device)
        again = (k[None] >= slots[:, None]) & slot_valid
        self.status[rows] = torch.where(again, TO_DO, self.status[rows])
