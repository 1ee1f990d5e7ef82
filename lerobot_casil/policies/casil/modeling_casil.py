"""CasIL: Cognition-Action-based Skill Imitation Learning (Chen et al., AAAI 2024) as a LeRobot policy.

Two levels, trained end to end on unlabeled demos plus per-task cognition priors (ordered skill texts):

- `CognitionGenerator` (high level) picks one of the K options (skills) when the previous one ends:
  F(o | G, observations since the last skill start, option chain so far). The option chain is embedded by an
  LSTM; the goal text G is fused with the observation tokens by FiLM; a transformer with the chain summary as
  query and the goal, observation and sub-goal (skill text) tokens as keys/values produces a vector scored
  against every option's embedding. It also predicts the skill's duration H(t).
- `SkillPolicy` (low level) is a small causal transformer (Decision-Transformer style) over the steps of the
  current skill, with the option (plus goal) as the first token; it predicts the action at every step and the
  number of steps left in the skill, which ends the skill at run time.

Training targets (which option is active at each frame, where its skill starts and ends) come from aligning
the prior texts with each demo once, before training (`lerobot_casil.alignment`); batches reach them through
the `index` column every LeRobot batch carries.
"""

import json
import logging
import math
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import torch
import torch.nn.functional as F
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.utils.constants import ACTION
from torch import Tensor, nn

from lerobot_casil.alignment import align_dataset
from lerobot_casil.model_card import ALIGNMENT_SUMMARY_FILENAME
from lerobot_casil.policies.casil.configuration_casil import CasILConfig
from lerobot_casil.policies.common.encoders import GLU, ObservationEncoder, observation_inputs
from lerobot_casil.policies.common.sequence import (
    CausalStepTransformer,
    masked_action_loss,
    push_history,
    window_validity,
)
from lerobot_casil.policies.common.tasks import TaskResolver, dataset_tasks
from lerobot_casil.priors import (
    DATASET_PRIORS_DIRNAME,
    PriorFileError,
    load_task_priors,
    option_vocabulary,
    skill_index,
)
from lerobot_casil.text import embed_texts

logger = logging.getLogger(__name__)
NEG_INF = -1e9  # finite "minus infinity" for masked logits: keeps softmax / cross-entropy NaN-free


class CognitionGenerator(nn.Module):
    """High level: which option (skill) to run next, and for how long."""

    def __init__(self, config: CasILConfig):
        super().__init__()
        d = config.dim_model
        self.goal_proj = GLU(config.text_feature_dim, config.text_embed_dim)
        self.goal_token = nn.Linear(config.text_embed_dim, d)
        self.film = nn.Linear(config.text_embed_dim, 2 * d)  # FiLM: per-channel scale and shift from G
        self.obs_pos = nn.Embedding(config.max_skill_steps, d)
        self.chain_start = nn.Parameter(torch.zeros(1, 1, d))  # the "no option yet" input of the LSTM
        self.chain_lstm = nn.LSTM(d, config.lstm_hidden_dim, batch_first=True)
        self.chain_out = nn.Linear(config.lstm_hidden_dim, d)
        layer = nn.TransformerDecoderLayer(
            d, config.n_heads, config.dim_feedforward, config.dropout, batch_first=True, norm_first=True
        )
        self.decoder = nn.TransformerDecoder(layer, config.n_layers)
        self.norm = nn.LayerNorm(d)
        self.query = nn.Linear(d, d)
        self.duration_head = nn.Linear(d, 1)

    def forward(
        self,
        goal_text: Tensor,  # (B, text_feature_dim)
        obs_tokens: Tensor,  # (B, W, d) encoded observations of the current skill so far
        obs_valid: Tensor,  # (B, W) bool
        obs_steps: Tensor,  # (B, W) long, step index inside the skill
        chain: Tensor,  # (B, K, d) embeddings of the task's options in prior order
        chain_len: Tensor,  # (B,) long: how many options of the chain have been run already
        subgoal_valid: Tensor,  # (B, K) bool: which chain slots are real skills of the task
        option_emb: Tensor,  # (V, d) every option's embedding
        option_allowed: Tensor,  # (B, V) bool: options of the sample's task
        queries: Tensor | None = None,  # (B, K+1, d) chain_queries(chain), when already computed
    ) -> tuple[Tensor, Tensor]:
        b, d = obs_tokens.shape[0], obs_tokens.shape[-1]
        g = self.goal_proj(goal_text)
        gamma, beta = self.film(g).chunk(2, dim=-1)
        fused = obs_tokens * (1 + gamma[:, None]) + beta[:, None] + self.obs_pos(obs_steps)
        if queries is None:
            queries = self.chain_queries(chain)
        query = queries.gather(1, chain_len.view(b, 1, 1).expand(b, 1, d))  # (B, 1, d)
        memory = torch.cat([self.goal_token(g)[:, None], fused, chain], dim=1)
        memory_pad = torch.cat([torch.zeros_like(obs_valid[:, :1]), ~obs_valid, ~subgoal_valid], dim=1)
        h = self.norm(self.decoder(query, memory, memory_key_padding_mask=memory_pad)[:, 0])
        logits = self.query(h) @ option_emb.T / math.sqrt(d)
        logits = logits.masked_fill(~option_allowed, NEG_INF)
        log_duration = self.duration_head(h).squeeze(-1)  # log(1 + H)
        return logits, log_duration

    def chain_queries(self, chain: Tensor) -> Tensor:
        """(B, K, d) option chain -> (B, K+1, d): row n is the query after the first n options have run.

        An LSTM over [start, o_1, ..., o_K]; being causal, its output at n summarises o_1..o_n only, so the
        options after n do not leak in. It depends on the task's chain alone, so run time computes it once.
        """
        b, d = chain.shape[0], chain.shape[-1]
        lstm_out, _ = self.chain_lstm(torch.cat([self.chain_start.expand(b, 1, d), chain], dim=1))
        return self.chain_out(lstm_out)


class SkillPolicy(nn.Module):
    """Low level: causal transformer over [option token, s_start, ..., s_t] of the current skill."""

    def __init__(self, config: CasILConfig, action_dim: int):
        super().__init__()
        d = config.dim_model
        self.goal_proj = GLU(config.text_feature_dim, d)
        self.body = CausalStepTransformer(
            d, config.n_heads, config.n_layers, config.dim_feedforward, config.dropout,
            window=config.history_length, max_steps=config.max_skill_steps,
        )
        self.action_head = nn.Linear(d, action_dim)
        self.remaining_head = nn.Linear(d, 1)

    def condition(self, option: Tensor, goal_text: Tensor) -> Tensor:
        """The first token: option (B, d) plus the projected goal text (B, Dt). Fixed for a whole skill."""
        return option + self.goal_proj(goal_text)

    def act(self, first: Tensor, obs_tokens: Tensor, obs_valid: Tensor, obs_steps: Tensor) -> tuple[Tensor, Tensor]:
        """first (B, d), obs_* (B, W, ...) -> actions (B, W, A), log(1 + remaining steps) (B, W)."""
        h = self.body(first, obs_tokens, obs_valid, obs_steps)
        return self.action_head(h), self.remaining_head(h).squeeze(-1)

    def forward(
        self, option: Tensor, goal_text: Tensor, obs_tokens: Tensor, obs_valid: Tensor, obs_steps: Tensor
    ) -> tuple[Tensor, Tensor]:
        return self.act(self.condition(option, goal_text), obs_tokens, obs_valid, obs_steps)


class _CognitionPass(NamedTuple):
    """A training batch's aligned targets, skill-local windows and the cognition generator's output."""

    index: Tensor  # (B,) dataset index of each sample's frame
    option: Tensor  # (B,) aligned option of each frame
    task: Tensor  # (B,) task id
    start: Tensor  # (B,) first frame of the frame's skill
    end: Tensor  # (B,) one past its last frame
    frames: Tensor  # (B, W) frame index of each window slot
    in_window: Tensor  # (B, W) bool: slot is a real frame of the episode (not LeRobot's padding)
    valid: Tensor  # (B, W) bool: slot is a real frame of the current skill
    steps: Tensor  # (B, W) step index inside the skill
    tokens: Tensor  # (B, W, d) encoded observations
    option_emb: Tensor  # (V, d)
    logits: Tensor  # (B, V) generator scores
    log_duration: Tensor  # (B,) predicted log(1 + H)


@dataclass
class _RolloutState:
    """What `select_action` remembers between steps, one row per environment."""

    option: Tensor  # (B,) active option id
    chain: Tensor  # (B,) number of skills started so far (the option chain's length)
    elapsed: Tensor  # (B,) steps spent in the active skill
    duration: Tensor  # (B,) the generator's predicted duration H of the active skill
    need_new: Tensor  # (B,) bool: call the generator before the next action
    history: Tensor  # (B, W, d) encoded observations of the active skill (right-aligned)
    history_len: Tensor  # (B,) valid entries at the right end of `history`
    task: Tensor  # (B,) task id
    option_emb: Tensor  # (V, d) option embeddings (recomputed only when the weights change)
    commanded: list[list[int]]  # per env: option ids to run next, in order, instead of the generator's choice
    queries: Tensor  # (B, K+1, d) the generator's chain queries for each env's task
    first: Tensor  # (B, d) the low level's first token (option + goal) of the active skill, set at its start
    slot_age: Tensor  # (W,) how many steps before the newest slot each history slot is: W-1, ..., 0


class CasILPolicy(PreTrainedPolicy):
    config_class = CasILConfig
    name = "casil"

    def __init__(self, config: CasILConfig, dataset_stats=None, dataset_meta=None, **kwargs):
        if not isinstance(config, CasILConfig):  # e.g. CasILPolicy.from_pretrained(<a bc or act checkpoint>)
            raise TypeError(f"CasILPolicy needs a casil config, got a {getattr(config, 'type', type(config).__name__)!r} "
                            "one: load that checkpoint with its own policy class (get_policy_class(config.type)).")
        super().__init__(config)
        config.validate_features()
        self.config = config
        if not config.task_priors:
            goal, opt = self._read_priors(dataset_meta)
        elif config.text_feature_dim <= 0:
            raise ValueError("config.task_priors is set but text_feature_dim is not: the checkpoint is incomplete.")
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

        self._has_alignment = False
        if dataset_meta is not None:
            self._setup_alignment(dataset_meta)
        self._task_ids = TaskResolver(self.tasks, "CasIL")
        self.reset()

    # ------------------------------------------------------------------ setup
    def _read_priors(self, dataset_meta) -> tuple[Tensor, Tensor]:
        """Fresh training run: read the dataset's prior files into the config; return (goal, option) embeddings."""
        if dataset_meta is None:
            raise ValueError(
                "A new CasIL policy needs its training dataset (for the task strings and cognition priors). "
                "Train it with lerobot-train, or load a trained one with --policy.path / from_pretrained (a "
                "checkpoint's config.json holds its task_priors; if loading one gave this error, that file has "
                "none and the checkpoint is incomplete)."
            )
        tasks = dataset_tasks(dataset_meta)
        path = self.config.priors_path or Path(dataset_meta.root) / DATASET_PRIORS_DIRNAME
        self.config.task_priors = load_task_priors(path, tasks)
        vocab = option_vocabulary(self.config.task_priors)
        emb = embed_texts(tasks + vocab, self.config.text_encoder)
        self.config.text_feature_dim = int(emb.shape[1])
        logger.info(f"CasIL priors: {self.config.task_priors}")
        return emb[: len(tasks)].clone(), emb[len(tasks) :].clone()  # clones: safetensors refuses shared storage

    def _build_task_tables(self) -> None:
        k_max = max(len(s) for s in self.config.task_priors.values())
        ids = torch.zeros(len(self.tasks), k_max, dtype=torch.long)
        valid = torch.zeros(len(self.tasks), k_max, dtype=torch.bool)
        allowed = torch.zeros(len(self.tasks), len(self.options), dtype=torch.bool)
        for t, task in enumerate(self.tasks):
            for k, skill in enumerate(self.config.task_priors[task]):
                ids[t, k] = self.options.index(skill)
                valid[t, k] = True
                allowed[t, ids[t, k]] = True
        self.register_buffer("task_option_ids", ids, persistent=False)
        self.register_buffer("task_option_valid", valid, persistent=False)
        self.register_buffer("task_option_allowed", allowed, persistent=False)
        self.register_buffer("task_num_skills", valid.sum(1), persistent=False)

    def _setup_alignment(self, dataset_meta) -> None:
        """Align every episode of the dataset with its task's priors and build per-frame lookup tables by `index`.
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
        self.alignment_summary = self._summarize_alignment(alignment, Path(dataset_meta.root))
        n = dataset_meta.total_frames
        tables = {k: torch.full((n,), -1, dtype=torch.long) for k in ("option", "pos", "start", "end", "task", "frame")}
        from_index = dict(
            zip(dataset_meta.episodes["episode_index"], dataset_meta.episodes["dataset_from_index"], strict=True)
        )
        for ep, starts in alignment.starts.items():
            task = alignment.tasks[ep]
            t_id = self.tasks.index(task)
            length = alignment.lengths[ep]
            bounds = [*starts, length]
            base = int(from_index[ep])
            for k in range(len(starts)):
                sl = slice(base + bounds[k], base + bounds[k + 1])
                tables["option"][sl] = int(self.task_option_ids[t_id, k])
                tables["pos"][sl] = k
                tables["start"][sl] = bounds[k]
                tables["end"][sl] = bounds[k + 1]
            tables["task"][base : base + length] = t_id
            tables["frame"][base : base + length] = torch.arange(length)
        for k, v in tables.items():
            self.register_buffer(f"_frame_{k}", v, persistent=False)
        self._has_alignment = True

    def _summarize_alignment(self, alignment, root: Path) -> dict:
        """Skill starts and durations per task, scored against the expert's true phases when the dataset has
        them (casil-collect writes them); saved with checkpoints and shown on the model card."""
        from lerobot_casil.annotate import boundary_statistics
        from lerobot_casil.collect import PHASES_FILENAME

        phases_path = root / PHASES_FILENAME
        phases = json.loads(phases_path.read_text()) if phases_path.is_file() else None
        return {"aligner": self.config.aligner,
                "tasks": boundary_statistics(alignment, self.config.task_priors, phases)}

    def _save_pretrained(self, save_directory: Path, state_dict: dict[str, Tensor] | None = None) -> None:
        super()._save_pretrained(save_directory, state_dict=state_dict)
        if self._has_alignment:  # what the demos were split into: for the model card and for people
            (Path(save_directory) / ALIGNMENT_SUMMARY_FILENAME).write_text(json.dumps(self.alignment_summary, indent=2))

    def generate_model_card(self, dataset_repo_id, model_type, license, tags, cfg=None, dataset_meta=None):
        """LeRobot's card plus the tasks' priors, the alignment of the demos and how to steer the skills."""
        from lerobot_casil.model_card import build_model_card

        summary = self.alignment_summary if self._has_alignment else None
        return build_model_card(self.config, dataset_repo_id, license, tags, cfg, dataset_meta, summary)

    # ------------------------------------------------------------------ shared pieces
    def get_optim_params(self) -> dict:
        return self.parameters()

    def option_embeddings(self) -> Tensor:
        """(V, d): text embedding of each skill (GLU-projected) plus a learned per-option vector."""
        return self.option_proj(self.option_text_emb) + self.option_id_emb.weight

    def _cognition(self, task, tokens, valid, steps, chain_len, option_emb, queries=None):
        chain = option_emb[self.task_option_ids[task]]  # (B, K, d)
        return self.generator(
            self.goal_text_emb[task],
            tokens,
            valid,
            steps,
            chain,
            chain_len,
            self.task_option_valid[task],
            option_emb,
            self.task_option_allowed[task],
            queries,
        )

    def _run_time_tables(self) -> tuple[Tensor, Tensor]:
        """(option embeddings (V, d), chain queries of every task (T, K+1, d)) for inference, recomputed only
        when a parameter or buffer changed (each tensor's in-place version counter: optimizer steps and
        load_state_dict bump it) or the policy moved to another device or dtype."""
        key = (self.option_text_emb.device, self.option_text_emb.dtype,
               *(t._version for t in (*self.parameters(), self.option_text_emb, self.goal_text_emb)))
        cached = getattr(self, "_tables_cache", None)
        if cached is None or cached[0] != key:
            option_emb = self.option_embeddings()
            queries = self.generator.chain_queries(option_emb[self.task_option_ids])
            self._tables_cache = cached = (key, option_emb, queries)
        return cached[1], cached[2]

    # ------------------------------------------------------------------ training
    def _cognition_pass(self, batch: dict[str, Tensor], chain_dropout: float = 0.0):
        """Aligned targets of the batch's frames, their skill-local windows and the generator's output."""
        if not self._has_alignment:
            raise RuntimeError("This CasIL policy was created without its training dataset; it cannot compute a loss.")
        cfg = self.config
        index = batch["index"].long().view(-1)
        if int(index.max()) >= self._frame_option.shape[0] or int(self._frame_option[index].min()) < 0:
            raise RuntimeError("Batch frames are missing from the alignment (was the dataset changed?).")
        option, pos = self._frame_option[index], self._frame_pos[index]
        start, end = self._frame_start[index], self._frame_end[index]
        task, frame = self._frame_task[index], self._frame_frame[index]
        b = index.shape[0]

        # Window of the last W frames; keep only those inside the current skill.
        frames = frame[:, None] + self.window_offsets  # (B, W) frame_index of each window slot
        in_window = window_validity(batch, b, cfg.history_length, index.device)
        valid, steps = self._skill_window(frames, start, in_window)
        tokens = self.obs_encoder(observation_inputs(batch), (b, cfg.history_length))

        option_emb = self.option_embeddings()
        chain_len = pos
        if chain_dropout > 0:
            chain_len = torch.where(torch.rand(b, device=pos.device) < chain_dropout, 0, pos)
        logits, log_duration = self._cognition(task, tokens, valid, steps, chain_len, option_emb)
        return _CognitionPass(index, option, task, start, end, frames, in_window, valid, steps, tokens, option_emb,
                              logits, log_duration)

    def _skill_window(self, frames: Tensor, start: Tensor, in_window: Tensor) -> tuple[Tensor, Tensor]:
        """(valid, in-skill step) of each window slot for a skill starting at frame `start` (B,): a slot is
        valid if it is a real frame at or after the start."""
        valid = (frames >= start[:, None]) & in_window
        return valid, (frames - start[:, None]).clamp(0, self.config.max_skill_steps - 1)

    @torch.no_grad()
    def cognition_predictions(self, batch: dict[str, Tensor], hide_chain: bool = False) -> tuple[Tensor, Tensor]:
        """(aligned option, generator's predicted option) per frame of a batch of the aligned dataset. The option
        chain so far is teacher-forced as in training, or hidden (`hide_chain`: the skill must be recognised
        from the goal and the observations alone, which the chain dropout of training teaches)."""
        p = self._cognition_pass(batch, chain_dropout=1.0 if hide_chain else 0.0)
        return p.option, p.logits.argmax(-1)

    def forward(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict]:
        cfg = self.config
        p = self._cognition_pass(batch, chain_dropout=cfg.chain_dropout if self.training else 0.0)
        option, start, end, frames, valid, steps, tokens = p.option, p.start, p.end, p.frames, p.valid, p.steps, p.tokens
        option_emb, logits, log_duration, task, b = p.option_emb, p.logits, p.log_duration, p.task, p.option.shape[0]
        cognition_loss = F.cross_entropy(logits, option)
        duration_loss = F.mse_loss(log_duration, torch.log1p((end - start).float()))

        if cfg.cognition_weight > 0:
            option_vec = option_emb[option]  # teacher forcing with the aligned option
        else:
            # "w/o Cognition": the option is latent, sampled straight-through so the action loss trains F.
            onehot = F.gumbel_softmax(logits, tau=cfg.gumbel_temperature, hard=True)
            option_vec = onehot @ option_emb
        ll_end, ll_valid, ll_steps = end, valid, steps
        if self.training and cfg.termination_overshoot > 0:
            option_vec, ll_end, ll_valid, ll_steps = self._overshoot(p, option_vec)
        actions, log_remaining = self.low_level(option_vec, self.goal_text_emb[task], tokens, ll_valid, ll_steps)

        target = batch[ACTION].reshape(b, cfg.history_length, -1)
        # Actions are learnt only on the frames of the skill the low level is conditioned on.
        action_loss = masked_action_loss(actions, target, ll_valid & (frames < ll_end[:, None]), cfg.action_loss)
        remaining = torch.log1p((ll_end[:, None] - 1 - frames).clamp(min=0).float())  # 0 on and past the last frame
        mask = ll_valid.float()
        remaining_loss = (((log_remaining - remaining) ** 2) * mask).sum() / mask.sum().clamp(min=1.0)

        loss = action_loss + cfg.termination_weight * (remaining_loss + duration_loss)
        if cfg.cognition_weight > 0:
            loss = loss + cfg.cognition_weight * cognition_loss
        accuracy = (logits.argmax(-1) == option).float().mean()
        return loss, {
            "action_loss": action_loss.item(),
            "cognition_loss": cognition_loss.item(),
            "cognition_acc": accuracy.item(),
            "remaining_loss": remaining_loss.item(),
            "duration_loss": duration_loss.item(),
        }

    def _overshoot(self, p: _CognitionPass, option_vec: Tensor, share: float = 0.5):
        """Low-level conditioning with termination targets past a skill's end.

        At run time a skill runs until the low level predicts (almost) no steps left. In the states just past
        its end (which the demos label with the next skill) the low level was never trained, so there its
        remaining-steps prediction is arbitrary, and a skill that misses its end wanders until the
        `max_duration_factor` safety net. So, for a `share` of the samples whose frame lies within the first
        `termination_overshoot` frames of a skill after the first, the low level is conditioned on the
        *previous* skill instead, over a window that runs from that skill's start past its end: it learns "0
        steps left" on the frames past the end (and that skill's actions on the frames before it).
        Returns (option vectors, skill end, valid, in-skill steps) for the low level.
        """
        into_skill = p.frames[:, -1] - p.start  # frames since the current skill started
        pick = (self._frame_pos[p.index] > 0) & (into_skill < self.config.termination_overshoot)
        pick &= torch.rand(into_skill.shape[0], device=into_skill.device) < share
        if not bool(pick.any()):
            return option_vec, p.end, p.valid, p.steps
        prev = (p.index - into_skill - 1).clamp(min=0)  # the previous skill's last frame (same episode where picked)
        option_vec = torch.where(pick[:, None], p.option_emb[self._frame_option[prev]], option_vec)
        valid, steps = self._skill_window(p.frames, torch.where(pick, self._frame_start[prev], p.start), p.in_window)
        return option_vec, torch.where(pick, p.start, p.end), valid, steps

    # ------------------------------------------------------------------ inference
    def reset(self):
        """Forget the option chain, the active skill, its history and any run-time skill commands (call at every
        episode start). `config.skill_order`, if set, is commanded again from the next step."""
        self._state = None
        self._pending_commands: list[tuple] = []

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
        self._command(("now", [skill], env_index))

    def set_skill_order(self, skills: list[int | str], env_index: int | None = None) -> None:
        """Run `skills` (texts or indices), in this order, at the next skill boundaries: the active skill
        finishes as usual, then each commanded skill replaces the generator's choice. An empty list hands
        control back to the generator."""
        self._command(("order", list(skills), env_index))

    def _command(self, command: tuple) -> None:
        self._pending_commands.append(command)
        if self._state is not None:
            self._apply_commands()

    @torch.inference_mode()  # the rollout state is made of inference tensors, which only change in this mode
    def _apply_commands(self) -> None:
        st = self._state
        commands, self._pending_commands = self._pending_commands, []  # a bad command is dropped, not retried
        for kind, skills, env_index in commands:
            rows = range(len(st.commanded)) if env_index is None else [env_index]
            resolved = {i: [self.resolve_skill(int(st.task[i]), x) for x in skills] for i in rows}  # may raise
            for i, ids in resolved.items():
                if kind == "now":
                    st.commanded[i] = ids + st.commanded[i]
                    st.need_new[i] = True
                else:
                    st.commanded[i] = ids

    def _new_state(self, b: int, task: Tensor) -> _RolloutState:
        dev, w, d = task.device, self.config.history_length, self.config.dim_model
        option_emb, task_queries = self._run_time_tables()
        zeros = torch.zeros(b, dtype=torch.long, device=dev)
        return _RolloutState(
            option=zeros.clone(),
            chain=zeros.clone(),
            elapsed=zeros.clone(),
            duration=torch.ones(b, device=dev),
            need_new=torch.ones(b, dtype=torch.bool, device=dev),
            history=torch.zeros(b, w, d, device=dev),
            history_len=zeros.clone(),
            task=task,
            option_emb=option_emb,
            commanded=[[self.resolve_skill(int(t), x) for x in self.config.skill_order] for t in task.tolist()],
            queries=task_queries[task],
            first=torch.zeros(b, d, device=dev),
            slot_age=torch.arange(w - 1, -1, -1, device=dev),
        )

    @torch.inference_mode()
    def predict_action_chunk(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        """One closed-loop step for every env in the batch: (B, 1, action_dim). Advances the skill state."""
        cfg = self.config
        obs = observation_inputs(batch)
        b = next(iter(obs.values())).shape[0]
        device = next(iter(obs.values())).device
        if self._state is None or self._state.history.shape[0] != b:
            self._state = self._new_state(b, self._task_ids(batch, b, device))
        if self._pending_commands:
            self._apply_commands()
        st = self._state

        token = self.obs_encoder(obs, (b,))
        new = st.need_new
        st.elapsed = torch.where(new, 0, st.elapsed)
        st.history_len = torch.where(new, 0, st.history_len)
        st.history, st.history_len, valid = push_history(st.history, st.history_len, token)
        steps = (st.elapsed[:, None] - st.slot_age[None]).clamp(0, cfg.max_skill_steps - 1)

        option_emb = st.option_emb
        if bool(new.any()):
            idx = new.nonzero().squeeze(1)
            k_max = self.task_option_ids.shape[1]
            logits, log_duration = self._cognition(
                st.task[idx], st.history[idx], valid[idx], steps[idx], st.chain[idx].clamp(max=k_max), option_emb,
                st.queries[idx],
            )
            chosen = logits.argmax(-1)
            for j, i in enumerate(idx.tolist()):
                if st.commanded[i]:  # a commanded skill replaces the generator's choice
                    chosen[j] = st.commanded[i].pop(0)
            st.option[idx] = chosen
            st.first[idx] = self.low_level.condition(option_emb[chosen], self.goal_text_emb[st.task[idx]])
            st.duration[idx] = torch.expm1(log_duration).clamp(min=1.0)
            st.chain[idx] += 1
            st.need_new = torch.zeros_like(new)

        actions, log_remaining = self.low_level.act(st.first, st.history, valid, steps)
        st.elapsed = st.elapsed + 1
        remaining = torch.expm1(log_remaining[:, -1])
        has_next = st.chain < self.task_num_skills[st.task]
        if any(st.commanded):  # commanded skills may go beyond the prior's K
            has_next = has_next | torch.tensor([bool(q) for q in st.commanded], device=device)
        done = (remaining < cfg.termination_threshold) | (st.elapsed >= cfg.max_duration_factor * st.duration)
        st.need_new = has_next & done
        return actions[:, -1:]

    @torch.inference_mode()
    def select_action(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        """The next action (B, action_dim). CasIL decides afresh at every step (closed loop), so no queue."""
        if self.training:  # switching modes walks every module (~0.4 ms), so only when needed
            self.eval()
        return self.predict_action_chunk(batch)[:, 0]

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
