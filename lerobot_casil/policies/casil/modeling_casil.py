"""CasIL: Cognition-Action-based Skill Imitation Learning (Chen et al., AAAI 2024) as a LeRobot policy.

Two levels, trained end to end on unlabeled demos plus per-task cognition priors (ordered skill texts):

    goal text G, prior skill texts ──(text encoder, once)──► goal / option embeddings (saved in the checkpoint)
    observations ──ObservationEncoder──► one token per step
                                            │
             ┌──────────────────────────────┴───────────────────────────────┐
             ▼                                                              ▼
    CognitionGenerator (cognition.py)                         SkillPolicy (skill_policy.py)
    at a skill boundary: next option, its duration H          every step: action + steps left in the skill
             │                                                              ▲
             └──────────── option embedding (teacher-forced in training) ───┘

Training targets (which option is active at each frame, where its skill starts and ends) come from aligning
the prior texts with each demo once, before training (`lerobot_casil.alignment`, `targets.py`). Loss =
action loss + cognition_weight * cognition cross-entropy + termination_weight * (steps-left + duration
regressions). At run time `rollout.py` keeps each env's active skill and switches skills when the low level
says the skill is over; `set_skill` / `set_skill_order` steer it.
"""

import copy
import json
import logging
from pathlib import Path
from typing import NamedTuple

import torch
import torch.nn.functional as F
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.utils.constants import ACTION
from torch import Tensor, nn

from lerobot_casil.alignment import align_dataset
from lerobot_casil.policies.casil.cognition import DONE, TO_DO, CognitionGenerator
from lerobot_casil.policies.casil.configuration_casil import CasILConfig
from lerobot_casil.policies.casil.model_card import (
    ALIGNMENT_SUMMARY_FILENAME,
    build_model_card,
    summarize_alignment,
)
from lerobot_casil.policies.casil.rollout import RolloutState, SkillCommand
from lerobot_casil.policies.casil.skill_policy import SkillPolicy
from lerobot_casil.policies.casil.targets import FrameTargets, SkillWindows
from lerobot_casil.policies.common.encoders import GLU, ObservationEncoder, observation_inputs
from lerobot_casil.policies.common.history import FrameMemory, training_frame_memory, with_history
from lerobot_casil.policies.common.loading import CheckpointError, CheckpointLoadingMixin
from lerobot_casil.policies.common.sequence import push_history, window_validity
from lerobot_casil.policies.common.tasks import SINGLE_TASK, TaskResolver, dataset_tasks
from lerobot_casil.policies.common.weight_average import WITHOUT_AVERAGE, WeightAveragingMixin
from lerobot_casil.priors import (
    DATASET_PRIORS_DIRNAME,
    PriorFileError,
    load_task_priors,
    option_vocabulary,
    read_priors_without_dataset,
    skill_index,
)
from lerobot_casil.text import embed_texts

logger = logging.getLogger(__name__)
NEW_TASK_HINT = ("To run it on a new task, give the task's prior: prior files with a '# task: <task string>' "
                 "header in --policy.extra_priors_path, or policy.add_tasks({task: [skill, ...]}).")


class CognitionPass(NamedTuple):
    """A training batch's targets and windows, its encoded observations and the cognition generator's output."""

    windows: SkillWindows
    tokens: Tensor  # (B, W, d) encoded observations
    option_emb: Tensor  # (V, d)
    logits: Tensor  # (B, K) generator scores of the task's prior slots
    log_duration: Tensor  # (B,) predicted log(1 + H)


class CasILPolicy(WeightAveragingMixin, CheckpointLoadingMixin, PreTrainedPolicy):
    """The LeRobot policy: builds the two levels, computes the training loss, runs them closed-loop."""

    config_class = CasILConfig
    name = "casil"
    # Checkpoints from before these fields existed were trained with in-skill step positions and the skill-local
    # window (reset at each skill switch), and without a weight average.
    legacy_field_values = {"step_positions": "skill", "termination_clock": False, "skill_local_history": True,
                           "mark_earlier_skills": False, **WITHOUT_AVERAGE}

    def __init__(self, config: CasILConfig, dataset_stats=None, dataset_meta=None, **kwargs):
        if not isinstance(config, CasILConfig):  # e.g. CasILPolicy.from_pretrained(<a bc or act checkpoint>)
            raise TypeError(f"CasILPolicy needs a casil config, got a {getattr(config, 'type', type(config).__name__)!r} "
                            "one: load that checkpoint with its own policy class (get_policy_class(config.type)).")
        super().__init__(config)
        config.validate_features()
        self.config = config
        if not config.task_priors and dataset_meta is not None:
            goal, opt = self._read_priors(dataset_meta)
        elif config.text_feature_dim <= 0:
            goal, opt = self._priors_from_config()
        else:
            # Placeholders of the right shape; the checkpoint's weights fill them.
            goal = torch.zeros(len(config.task_priors), config.text_feature_dim)
            opt = torch.zeros(len(option_vocabulary(config.task_priors)), config.text_feature_dim)
        self.tasks = list(config.task_priors)
        self.options = option_vocabulary(config.task_priors)
        self._build_task_tables()
        # Persistent: saved in model.safetensors so inference needs no text model.
        self.register_buffer("goal_text_emb", goal)
        self.register_buffer("option_text_emb", opt)

        d = config.dim_model
        self.obs_encoder = ObservationEncoder(config)
        self.option_proj = GLU(config.text_feature_dim, d)
        self.option_id_emb = nn.Embedding(len(self.options), d)
        self.generator = CognitionGenerator(config)
        self.low_level = SkillPolicy(config, config.action_feature.shape[0])
        self.register_buffer("window_offsets", torch.arange(1 - config.history_length, 1), persistent=False)

        self.targets: FrameTargets | None = None  # the training dataset's aligned per-frame targets
        self._frames: FrameMemory | None = None  # its frames, for the history windows (history_from_memory)
        if dataset_meta is not None:
            self.attach_dataset(dataset_meta)
        self._task_ids = TaskResolver(self.tasks, "CasIL", NEW_TASK_HINT)
        self._init_weight_average()  # last: it copies every parameter
        self.reset()

    @classmethod
    def from_pretrained(cls, pretrained_name_or_path, *args, **kwargs):
        """LeRobot's loading, then the tasks of `config.extra_priors_path` that the checkpoint does not know are
        added (`add_tasks`), so `lerobot-eval --policy.extra_priors_path=DIR` runs a trained policy on new tasks."""
        policy = super().from_pretrained(pretrained_name_or_path, *args, **kwargs)
        if policy.config.extra_priors_path:
            extra = read_priors_without_dataset(policy.config.extra_priors_path)
            new = {t: s for t, s in extra.items() if t not in policy.config.task_priors}
            if new:
                policy.add_tasks(new)
        return policy

    def add_tasks(self, task_priors: dict[str, list[str]]) -> None:
        """Teach a trained policy new tasks from their priors alone: {task string: [skill text, ...]}. The goal
        and skill texts are embedded with the policy's `text_encoder`; a skill text the policy has never seen
        gets no learned option vector (only its text embedding), so it is best if the new priors reorder or
        recombine known skills. The generator reads the new prior's slots in order; nothing is retrained."""
        known = self.config.task_priors
        clash = [t for t in task_priors if t in known and known[t] != task_priors[t]]
        if clash:
            raise PriorFileError(f"Tasks {clash} are already known to this policy with other priors: "
                                 f"{ {t: known[t] for t in clash} }.")
        new = {t: list(s) for t, s in task_priors.items() if t not in known}
        if not new:
            return
        for task, skills in new.items():
            if not skills:
                raise PriorFileError(f"The prior of new task {task!r} lists no skills.")
        device = self.goal_text_emb.device
        new_options = [o for o in option_vocabulary(new) if o not in self.options]
        emb = embed_texts(list(new) + new_options, self.config.text_encoder).to(device, self.goal_text_emb.dtype)
        if emb.shape[1] != self.goal_text_emb.shape[1]:
            raise PriorFileError(f"The text encoder {self.config.text_encoder!r} gives {emb.shape[1]}-d embeddings, "
                                 f"the policy was trained on {self.goal_text_emb.shape[1]}-d ones.")
        self.goal_text_emb = torch.cat([self.goal_text_emb, emb[: len(new)]])
        self.option_text_emb = torch.cat([self.option_text_emb, emb[len(new) :]])
        if new_options:  # unseen skills: a zero learned vector, the text embedding alone
            old = self.option_id_emb
            self.option_id_emb = nn.Embedding(old.num_embeddings + len(new_options), old.embedding_dim).to(device)
            with torch.no_grad():
                self.option_id_emb.weight.zero_()
                self.option_id_emb.weight[: old.num_embeddings] = old.weight
        self.config.task_priors = {**self.config.task_priors, **new}
        self.tasks = list(self.config.task_priors)
        self.options = option_vocabulary(self.config.task_priors)
        self._build_task_tables(device)
        self._task_ids = TaskResolver(self.tasks, "CasIL", NEW_TASK_HINT)
        self._tables_cache = None  # new tensors can repeat the old ones' version counters
        self.reset()

    # ------------------------------------------------------------------ setup
    def _read_priors(self, dataset_meta) -> tuple[Tensor, Tensor]:
        """Fresh training run: read the dataset's prior files into the config; return (goal, option) embeddings."""
        tasks = dataset_tasks(dataset_meta)
        path = self.config.priors_path or Path(dataset_meta.root) / DATASET_PRIORS_DIRNAME
        self.config.task_priors = load_task_priors(path, tasks)
        logger.info(f"CasIL priors: {self.config.task_priors}")
        return self._embed_priors()

    def _priors_from_config(self) -> tuple[Tensor, Tensor]:
        """A policy built from its config alone (no dataset): its tasks and skills are `task_priors`, else the
        prior files of `priors_path` (each with a `# task:` header), else one task, SINGLE_TASK, with one skill,
        the whole task. The texts are embedded now, so the policy is complete."""
        if not self.config.task_priors:
            if self.config.priors_path:
                self.config.task_priors = read_priors_without_dataset(self.config.priors_path)
            else:
                logger.info(f"CasIL built without a dataset or priors: one task, {SINGLE_TASK!r}, with one skill.")
                self.config.task_priors = {SINGLE_TASK: [SINGLE_TASK]}
        return self._embed_priors()

    def _embed_priors(self) -> tuple[Tensor, Tensor]:
        tasks = list(self.config.task_priors)
        emb = embed_texts(tasks + option_vocabulary(self.config.task_priors), self.config.text_encoder)
        self.config.text_feature_dim = int(emb.shape[1])
        return emb[: len(tasks)].clone(), emb[len(tasks) :].clone()  # clones: safetensors refuses shared storage

    @classmethod
    def _check_saved_config(cls, folder: Path, saved: dict) -> None:
        # Without it, loading would build the single-task default and fail on the weights' shapes.
        if not saved.get("task_priors"):
            raise CheckpointError(
                f"{folder / 'config.json'} has no task_priors: the checkpoint is incomplete (a trained CasIL "
                "checkpoint stores its tasks and skills there). Re-copy it, or train a new policy on its training "
                "dataset."
            )

    def _build_task_tables(self, device=None) -> None:
        k_max = max(len(s) for s in self.config.task_priors.values())
        ids = torch.zeros(len(self.tasks), k_max, dtype=torch.long)
        valid = torch.zeros(len(self.tasks), k_max, dtype=torch.bool)
        for t, task in enumerate(self.tasks):
            for k, skill in enumerate(self.config.task_priors[task]):
                ids[t, k] = self.options.index(skill)
                valid[t, k] = True
        self.register_buffer("task_option_ids", ids.to(device), persistent=False)
        self.register_buffer("task_option_valid", valid.to(device), persistent=False)

    def attach_dataset(self, dataset_meta) -> None:
        """Align every episode of the dataset with its task's priors and build its per-frame training targets.
        Called for the training dataset; calling it with another dataset of the same tasks (held-out demos) makes
        `cognition_predictions` score the generator there."""
        names = {int(r.task_index): t for t, r in dataset_meta.tasks.iterrows()} if dataset_meta.tasks is not None else {}
        if not names or dataset_meta.total_frames == 0:
            raise ValueError(f"The dataset at {dataset_meta.root} has no frames; CasIL cannot train on it.")
        missing = [t for t in names.values() if t not in self.config.task_priors]
        if missing:
            raise PriorFileError(
                f"Dataset tasks {missing} have no cognition priors in this policy (known tasks: {self.tasks}). "
                "Train a new policy on this dataset, with a prior file per task."
            )
        alignment = align_dataset(
            dataset_meta.root,
            dataset_meta.features,
            names,
            self.config.task_priors,
            aligner=self.config.aligner,
            use_cache=self.config.use_alignment_cache,
            alignment_model=self.config.alignment_model,
            camera=self.config.alignment_camera,
            text_encoder=self.config.text_encoder,
            neighbours=self.config.alignment_neighbours,
        )
        self.alignment = alignment
        self.alignment_summary = summarize_alignment(alignment, Path(dataset_meta.root), self.config)
        self.targets = FrameTargets(alignment, dataset_meta, self.tasks, self.task_option_ids).to(
            self.task_option_ids.device
        )
        self._frames = training_frame_memory(self.config, dataset_meta)

    def _save_pretrained(self, save_directory: Path, state_dict: dict[str, Tensor] | None = None) -> None:
        super()._save_pretrained(save_directory, state_dict=state_dict)
        if self.targets is not None:  # what the demos were split into: for the model card and for people
            (Path(save_directory) / ALIGNMENT_SUMMARY_FILENAME).write_text(json.dumps(self.alignment_summary, indent=2))

    def generate_model_card(self, dataset_repo_id, model_type, license, tags, cfg=None, dataset_meta=None):
        """LeRobot's card plus the tasks' priors, the alignment of the demos and how to steer the skills."""
        summary = self.alignment_summary if self.targets is not None else None
        return build_model_card(self.config, dataset_repo_id, license, tags, cfg, dataset_meta, summary)

    # ------------------------------------------------------------------ shared pieces
    def get_optim_params(self) -> dict:
        return self.parameters()

    def option_embeddings(self) -> Tensor:
        """(V, d): text embedding of each skill (GLU-projected) plus a learned per-option vector."""
        return self.option_proj(self.option_text_emb) + self.option_id_emb.weight

    def _cognition(self, task, tokens, valid, steps, status, executed, executed_len, chain_known, option_emb):
        """Slot logits (B, K) and log(1 + H) (B,) for the samples' tasks, after the options `executed` (B, L) (the
        first `executed_len` of each row), which left the prior's slots in `status` (B, K); both are ignored
        where `chain_known` is False."""
        slot_options, slot_valid = self.task_option_ids[task], self.task_option_valid[task]  # (B, K)
        return self.generator(self.goal_text_emb[task], tokens, valid, steps, option_emb[slot_options], slot_valid,
                              status, option_emb[executed], executed_len, chain_known)

    def _run_time_option_embeddings(self) -> Tensor:
        """Option embeddings (V, d) for inference, recomputed only when a parameter or buffer changed (each
        tensor's in-place version counter: optimizer steps and load_state_dict bump it) or the policy moved to
        another device or dtype."""
        key = (self.option_text_emb.device, self.option_text_emb.dtype,
               *(t._version for t in (*self.parameters(), self.option_text_emb, self.goal_text_emb)))
        cached = getattr(self, "_tables_cache", None)
        if cached is None or cached[0] != key:
            self._tables_cache = cached = (key, self.option_embeddings())
        return cached[1]

    def low_level_window(self, in_window: Tensor, in_skill: Tensor) -> tuple[Tensor, Tensor | None]:
        """(valid slots, earlier-skill marks or None) of the low level's window, from its real frames and those
        of the current skill (both (B, W) bool; the same in training and at run time): the skill's own steps
        with the skill-local reset, else every real frame, with the earlier skills' ones marked when
        `mark_earlier_skills`."""
        if self.config.skill_local_history:
            return in_skill, None
        return in_window, (in_window & ~in_skill) if self.config.marks_earlier_skills else None

    # ------------------------------------------------------------------ training
    def _cognition_pass(self, batch: dict[str, Tensor], chain_dropout: float = 0.0) -> CognitionPass:
        """Aligned targets of the batch's frames, their skill-local windows and the generator's output."""
        if self.targets is None:
            raise RuntimeError("This CasIL policy was created without its training dataset; it cannot compute a loss.")
        cfg = self.config
        batch = with_history(self._frames, batch)
        index = batch["index"].long().view(-1)
        b = index.shape[0]
        in_window = window_validity(batch, b, cfg.history_length, index.device)
        w = self.targets.windows(index, in_window, self.window_offsets, cfg.max_skill_steps)
        tokens = self.obs_encoder(observation_inputs(batch), (b, cfg.history_length))

        option_emb = self.option_embeddings()
        # The options run before this one, teacher-forced from the alignment: the prior's first `position` slots.
        executed = self.task_option_ids[w.task]
        slots = torch.arange(executed.shape[1], device=index.device)
        status = torch.where(slots[None] < w.position[:, None], DONE, TO_DO)
        chain_known = torch.rand(b, device=index.device) >= chain_dropout
        logits, log_duration = self._cognition(w.task, tokens, w.valid, w.steps, status, executed, w.position,
                                               chain_known, option_emb)
        return CognitionPass(w, tokens, option_emb, logits, log_duration)

    @torch.no_grad()
    def cognition_predictions(self, batch: dict[str, Tensor], hide_chain: bool = False) -> tuple[Tensor, Tensor]:
        """(aligned option, generator's predicted option) per frame of a batch of the aligned dataset. The option
        chain so far is teacher-forced as in training, or hidden (`hide_chain`: the skill must be recognised
        from the goal and the observations alone, which the chain dropout of training teaches)."""
        p = self._cognition_pass(batch, chain_dropout=1.0 if hide_chain else 0.0)
        return p.windows.option, self.task_option_ids[p.windows.task, p.logits.argmax(-1)]

    def forward(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict]:
        cfg = self.config
        batch = with_history(self._frames, batch)  # (the cognition pass would do it too; the loss needs it)
        p = self._cognition_pass(batch, chain_dropout=cfg.chain_dropout if self.training else 0.0)
        w, b = p.windows, p.windows.option.shape[0]
        cognition_loss = F.cross_entropy(p.logits, w.position)  # the slot of the prior that starts here
        duration_loss = F.mse_loss(p.log_duration, torch.log1p((w.end - w.start).float()))

        if cfg.cognition_weight > 0:
            option_vec = p.option_emb[w.option]  # teacher forcing with the aligned option
        else:
            # "w/o Cognition": the option is latent, sampled straight-through so the action loss trains F.
            onehot = F.gumbel_softmax(p.logits, tau=cfg.gumbel_temperature, hard=True)  # (B, K) over the slots
            option_vec = torch.einsum("bk,bkd->bd", onehot, p.option_emb[self.task_option_ids[w.task]])
        ll_end, ll_valid, ll_steps = w.end, w.valid, w.steps
        if self.training and cfg.termination_overshoot > 0:
            option_vec, ll_end, ll_valid, ll_steps = self.targets.overshoot(
                w, option_vec, p.option_emb, cfg.termination_overshoot, cfg.max_skill_steps
            )
        # The low level's losses stay on the skill's frames, where its option token is the right one.
        context, earlier = self.low_level_window(w.in_window, ll_valid)
        head_out, log_remaining = self.low_level(option_vec, self.goal_text_emb[w.task], p.tokens, context, ll_steps,
                                                earlier)

        target = batch[ACTION].reshape(b, cfg.history_length, -1)
        # Actions are learnt only on the frames of the skill the low level is conditioned on.
        action_loss = self.low_level.action_head.loss(head_out, target, ll_valid & (w.frames < ll_end[:, None]))
        remaining = torch.log1p((ll_end[:, None] - 1 - w.frames).clamp(min=0).float())  # 0 on and past the last frame
        mask = ll_valid.float()
        remaining_loss = (((log_remaining - remaining) ** 2) * mask).sum() / mask.sum().clamp(min=1.0)

        loss = action_loss + cfg.termination_weight * (remaining_loss + duration_loss)
        if cfg.cognition_weight > 0:
            loss = loss + cfg.cognition_weight * cognition_loss
        accuracy = (p.logits.argmax(-1) == w.position).float().mean()
        return loss, {
            "action_loss": action_loss.item(),
            "cognition_loss": cognition_loss.item(),
            "cognition_acc": accuracy.item(),
            "remaining_loss": remaining_loss.item(),
            "duration_loss": duration_loss.item(),
        }

    # ------------------------------------------------------------------ inference
    def reset(self):
        """Forget the option chain, the active skill, its history and any run-time skill commands (call at every
        episode start). `config.skill_order`, if set, is commanded again from the next step."""
        self._state: RolloutState | None = None
        self._pending_commands: list[SkillCommand] = []

    # ------------------------------------------------------------------ steering
    def resolve_skill(self, task: int, skill: int | str) -> int:
        """Option id of `skill` (its text, or its 0-based position in the task's prior list) for task id `task`."""
        priors = self.config.task_priors[self.tasks[task]]
        return self.options.index(priors[skill_index(priors, skill, self.tasks[task])])

    def set_skill(self, skill: int | str, env_index: int | None = None) -> None:
        """Switch to `skill` (its text or 0-based index in the task's priors) at the next step, instead of what
        the cognition generator would choose; afterwards the generator (or any commanded order) takes over
        again. `env_index` None: every env of the batch. Raises ValueError, listing the known skills, for an
        unknown skill (checked at once when the task is known, i.e. after the episode's first step)."""
        self._command(SkillCommand("now", [skill], env_index))

    def set_skill_order(self, skills: list[int | str], env_index: int | None = None) -> None:
        """Run `skills` (texts or indices), in this order, at the next skill boundaries: the active skill
        finishes as usual, then each commanded skill replaces the generator's choice. An empty list hands
        control back to the generator."""
        self._command(SkillCommand("order", list(skills), env_index))

    def _command(self, command: SkillCommand) -> None:
        self._pending_commands.append(command)
        if self._state is not None:
            self._apply_pending(self._state)

    def _apply_pending(self, state: RolloutState) -> None:
        """Apply the pending commands to `state` and forget them (a bad command raises and is dropped, not
        retried at every later step)."""
        commands, self._pending_commands = self._pending_commands, []
        self._apply_commands(state, commands)

    @torch.inference_mode()  # the rollout state is made of inference tensors, which only change in this mode
    def _apply_commands(self, state: RolloutState, commands: list[SkillCommand]) -> None:
        for command in commands:
            state.apply(command, self.resolve_skill)

    def _new_state(self, task: Tensor) -> RolloutState:
        commanded = [[self.resolve_skill(int(t), x) for x in self.config.skill_order] for t in task.tolist()]
        return RolloutState.start(task, self.config.history_length, self.config.dim_model,
                                  self._run_time_option_embeddings(), self.task_option_valid[task], commanded)

    @torch.inference_mode()
    def predict_action_chunk(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        """The action the current skill state implies for this observation, for every env in the batch:
        (B, 1, action_dim). Changes nothing: the skill state advances only in `select_action`, so calling this
        any number of times (to inspect, or from a second consumer) leaves the rollout as it was."""
        return self._step(batch, commit=False)

    def _step(self, batch: dict[str, Tensor], commit: bool) -> Tensor:
        """One closed-loop step from the current state. `commit`: the step's state becomes the policy's (and
        pending skill commands are consumed); otherwise it runs on a copy and the policy is left unchanged."""
        cfg = self.config
        obs = observation_inputs(batch)
        b = next(iter(obs.values())).shape[0]
        device = next(iter(obs.values())).device
        if self._state is None or self._state.history.shape[0] != b:
            st = self._new_state(self._task_ids(batch, b, device))
        else:
            st = self._state if commit else copy.deepcopy(self._state)
        if self._pending_commands:
            if commit:
                self._apply_pending(st)
            else:
                self._apply_commands(st, self._pending_commands)  # commands are read, not changed

        token = self.obs_encoder(obs, (b,))
        new = st.need_new
        st.begin_skills(new, keep_history=not cfg.skill_local_history)
        st.history, st.history_len, valid = push_history(st.history, st.history_len, token)
        steps = (st.elapsed[:, None] - st.slot_age[None]).clamp(0, cfg.max_skill_steps - 1)
        # The active skill's own steps, which the generator always reads (as in training): all of `valid` when the
        # history resets at each switch, else its newest `elapsed + 1` slots.
        in_skill = valid if cfg.skill_local_history else valid & (st.slot_age[None] <= st.elapsed[:, None])

        option_emb = st.option_emb
        if bool(new.any()):  # the envs whose skill ended: the generator (or a command) picks the next one
            idx = new.nonzero().squeeze(1)
            task = st.task[idx]
            # Lost (with recognise_when_lost): the chain is hidden, the skill is recognised from the state. A
            # commanded next skill wins: no recognising, nothing reopened.
            lost = st.lost[idx]
            if bool(lost.any()):
                lost = lost & torch.tensor([not st.commanded[i] for i in idx.tolist()], device=device)
            logits, log_duration = self._cognition(
                task, st.history[idx], in_skill[idx], steps[idx], st.status[idx], st.executed[idx], st.chain[idx],
                ~lost, option_emb,
            )
            slot = logits.argmax(-1)
            if bool(lost.any()):
                st.reopen(idx[lost], slot[lost], self.task_option_valid[task[lost]])
            chosen = st.pop_commanded(idx.tolist(), self.task_option_ids[task, slot])
            st.option[idx] = chosen
            st.first[idx] = self.low_level.condition(option_emb[chosen], self.goal_text_emb[task])
            st.duration[idx] = torch.expm1(log_duration).clamp(min=1.0)
            st.record(idx, chosen, self.task_option_ids[task], self.task_option_valid[task])
            st.need_new = torch.zeros_like(new)

        context, earlier = self.low_level_window(valid, in_skill)
        head_out, log_remaining = self.low_level.act(st.first, st.history, context, steps, earlier)
        st.elapsed = st.elapsed + 1
        remaining = torch.expm1(log_remaining[:, -1])
        st.need_new = st.skill_ended(remaining, cfg.termination_threshold, cfg.termination_fraction,
                                       cfg.max_duration_factor, cfg.recognise_when_lost, cfg.stall_patience)
        if commit:
            self._state = st
        return self.low_level.action_head.actions(head_out[:, -1:])

    @torch.inference_mode()
    def select_action(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        """The next action (B, action_dim), advancing the skill state by one step. CasIL decides afresh at every
        step (closed loop), so no queue."""
        if self.training:  # switching modes walks every module (~0.4 ms), so only when needed
            self.eval()
        return self._step(batch, commit=True)[:, 0]

    def current_skills(self) -> list[dict]:
        """The active skill of each env: {"position": k in the chain, "option": id, "text": skill text}."""
        if self._state is None:
            return []
        return [
            {"position": int(c) - 1, "option": int(o), "text": self.options[int(o)]}
            for o, c in zip(self._state.option, self._state.chain, strict=True)
        ]

    @property
    def current_skill(self) -> str | None:
        """Text of the skill env 0 is executing, or None before the first step."""
        skills = self.current_skills()
        return skills[0]["text"] if skills else None
