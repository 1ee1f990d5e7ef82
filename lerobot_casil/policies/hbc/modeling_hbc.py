"""H-BC: option-based hierarchical behavioural cloning trained by EM (Zhang et al., 2021), a baseline of the paper.

Model, with K latent options c and a special "start" option (index K) before the first step:

    p(c_t | s_t, c_{t-1})  option-transition policy (softmax over K)
    pi(a_t | s_t, c_t)     K Gaussian low-level policies (shared trunk, per-option mean and log-std)

Training maximises the marginal likelihood of each demo window's actions over every option sequence,

    log p(a_1..a_W | s_1..s_W) = log sum_{c_1..c_W} prod_t p(c_t | s_t, c_{t-1}) pi(a_t | s_t, c_t),

computed by the forward recursion in log space (O(W K^2)). Its gradient is the expected complete-data
gradient under the forward-backward posteriors (Fisher's identity), so each optimiser step is a generalised
EM step: autograd's backward pass through the recursion *is* the backward pass of forward-backward, and no
posterior is materialised. Windows that begin at the episode start begin from the start option; other
windows begin from a uniform belief over the K options.

At run time the option is inferred online and greedily: c_t = argmax p(c | s_t, c_{t-1}), then the mean
action of pi(. | s_t, c_t).
"""

import math
from pathlib import Path

import torch
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.utils.constants import ACTION
from torch import Tensor, nn

from lerobot_casil.policies.common.encoders import ObservationEncoder, observation_inputs
from lerobot_casil.policies.common.goal import LEGACY_FIELD_VALUES, GoalConditioning, rename_legacy_task_table
from lerobot_casil.policies.common.history import training_frame_memory, with_history
from lerobot_casil.policies.common.loading import CheckpointLoadingMixin
from lerobot_casil.policies.common.weight_average import WITHOUT_AVERAGE, WeightAveragingMixin
from lerobot_casil.policies.common.sequence import window_validity
from lerobot_casil.policies.common.tasks import SINGLE_TASK, dataset_tasks
from lerobot_casil.policies.hbc.configuration_hbc import HBCConfig
from lerobot_casil.priors import (
    DATASET_PRIORS_DIRNAME,
    load_task_priors,
    option_vocabulary,
    read_priors_without_dataset,
)

NEG_INF = -1e9  # finite "log 0": keeps logsumexp and its gradient NaN-free


class OptionConditionedMLP(nn.Module):
    """An MLP of [token; option] evaluated for every option at once: (..., d) -> (..., n_options, out_dim).

    The first layer of an MLP on a concatenation is a sum of two projections, so the token is projected once
    and each option contributes a learned vector in the hidden space (rather than running the first layer on
    n_options concatenated copies).
    """

    def __init__(self, in_dim: int, n_options: int, hidden: int, out_dim: int, n_layers: int, dropout: float):
        super().__init__()
        self.token_in = nn.Linear(in_dim, hidden)
        self.option_in = nn.Embedding(n_options, hidden)
        layers = [nn.GELU(), nn.Dropout(dropout)]
        for _ in range(n_layers - 1):
            layers += [nn.Linear(hidden, hidden), nn.GELU(), nn.Dropout(dropout)]
        self.rest = nn.Sequential(*layers, nn.Linear(hidden, out_dim))

    def forward(self, tokens: Tensor) -> Tensor:
        return self.rest(self.token_in(tokens).unsqueeze(-2) + self.option_in.weight)


class HBCPolicy(WeightAveragingMixin, CheckpointLoadingMixin, PreTrainedPolicy):
    config_class = HBCConfig
    name = "hbc"
    legacy_field_values = {**LEGACY_FIELD_VALUES, **WITHOUT_AVERAGE}

    def __init__(self, config: HBCConfig, dataset_stats=None, dataset_meta=None, **kwargs):
        super().__init__(config)
        config.validate_features()
        self.config = config
        if not config.tasks or config.num_options == 0:
            self._read_dataset(dataset_meta)
        k, d, a = config.num_options, config.dim_model, config.action_feature.shape[0]
        self.obs_encoder = ObservationEncoder(config)
        self.goal = GoalConditioning(config, d, "H-BC")  # added to every observation token, so both levels see it
        # p(c_t | s_t, c_{t-1}) for each of the K+1 previous options (K is "start"), and the K low-level means.
        self.transition = OptionConditionedMLP(d, k + 1, d, k, config.n_layers, config.dropout)
        self.low_level = OptionConditionedMLP(d, k, d, a, config.n_layers, config.dropout)
        self.log_std = nn.Parameter(torch.zeros(k, a))

        # Training only: where each episode starts in the dataset, to tell windows that begin at frame 0.
        self.register_buffer("_episode_from_index", None, persistent=False)
        if dataset_meta is not None and dataset_meta.episodes is not None:
            starts = torch.full((int(max(dataset_meta.episodes["episode_index"])) + 1,), -1, dtype=torch.long)
            for ep, start in zip(
                dataset_meta.episodes["episode_index"], dataset_meta.episodes["dataset_from_index"], strict=True
            ):
                starts[int(ep)] = int(start)
            self.register_buffer("_episode_from_index", starts, persistent=False)
        self._frames = training_frame_memory(config, dataset_meta)
        self._register_load_state_dict_pre_hook(rename_legacy_task_table)
        self._init_weight_average()  # last: it copies every parameter
        self.reset()

    def _read_dataset(self, dataset_meta) -> None:
        """Tasks and skill count from the training dataset and its prior files; built from its config alone (no
        dataset): the config's tasks (default one, SINGLE_TASK) and `num_options` (default: the number of distinct
        skills in `priors_path`'s files, else 1)."""
        if dataset_meta is None:
            priors = read_priors_without_dataset(self.config.priors_path) if self.config.priors_path else {}
            self.config.tasks = self.config.tasks or list(priors) or [SINGLE_TASK]
            self.config.num_options = self.config.num_options or len(option_vocabulary(priors)) or 1
            return
        self.config.tasks = self.config.tasks or dataset_tasks(dataset_meta)
        if self.config.num_options == 0:
            path = self.config.priors_path or Path(dataset_meta.root) / DATASET_PRIORS_DIRNAME
            priors = load_task_priors(path, self.config.tasks)
            self.config.num_options = len(option_vocabulary(priors))

    def get_optim_params(self) -> dict:
        return self.parameters()

    # ------------------------------------------------------------------ the two levels
    def _encode(self, batch: dict[str, Tensor], leading: tuple[int, ...], goal: Tensor) -> Tensor:
        """Observation tokens (*leading, d) plus the (B, d) goal token, broadcast over the window."""
        tokens = self.obs_encoder(observation_inputs(batch), leading)
        return tokens + goal.view(goal.shape[0], *([1] * (len(leading) - 1)), -1)

    def _transition_logp(self, tokens: Tensor) -> Tensor:
        """(..., d) -> (..., K+1 previous options, K next options) log-probabilities."""
        return self.transition(tokens).log_softmax(-1)

    def _action_means(self, tokens: Tensor) -> Tensor:
        """(..., d) -> (..., K, A) mean action of every option's low-level policy."""
        return self.low_level(tokens)

    def _action_logp(self, tokens: Tensor, actions: Tensor) -> tuple[Tensor, Tensor]:
        """log pi(a | s, c) for every option: (B, W, K), and the means (B, W, K, A)."""
        means = self._action_means(tokens)
        log_std = self.log_std.clamp(self.config.min_log_std, self.config.max_log_std)
        z = (actions.unsqueeze(-2) - means) / log_std.exp()
        logp = -0.5 * z.pow(2) - log_std - 0.5 * math.log(2 * math.pi)
        return logp.sum(-1), means

    # ------------------------------------------------------------------ training
    def _window_starts_episode(self, batch: dict[str, Tensor], valid: Tensor) -> Tensor:
        at_start = ~valid[:, 0]  # LeRobot padded the window: it reaches back before frame 0
        if self._episode_from_index is not None and "index" in batch and "episode_index" in batch:
            first = batch["index"].long().view(-1) - (self.config.history_length - 1)
            ep = batch["episode_index"].long().view(-1).clamp(max=self._episode_from_index.shape[0] - 1)
            at_start = at_start | (first == self._episode_from_index[ep])
        return at_start

    def forward(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict]:
        cfg = self.config
        k, w = cfg.num_options, cfg.history_length
        batch = with_history(self._frames, batch)
        target = batch[ACTION]
        b, device = target.shape[0], target.device
        target = target.reshape(b, w, -1)
        valid = window_validity(batch, b, w, device)
        tokens = self._encode(batch, (b, w), self.goal(batch, b, device))
        log_trans = self._transition_logp(tokens)  # (B, W, K+1, K)
        log_act, means = self._action_logp(tokens, target)  # (B, W, K), (B, W, K, A)

        # Belief over the previous option before the first step: the start option or uniform over K.
        start = torch.full((b, k + 1), NEG_INF, device=device)
        start[:, k] = 0.0
        uniform = torch.full((b, k + 1), -math.log(k), device=device)
        uniform[:, k] = NEG_INF
        alpha = torch.where(self._window_starts_episode(batch, valid)[:, None], start, uniform)
        no_start = torch.full((b, 1), NEG_INF, device=device)
        best = []
        for t in range(w):
            # alpha_t(c) = log pi(a_t|s_t,c) + logsumexp_{c'} [alpha_{t-1}(c') + log p(c|s_t,c')]
            step = torch.logsumexp(alpha.unsqueeze(-1) + log_trans[:, t], dim=1) + log_act[:, t]
            best.append(step.argmax(-1))
            alpha = torch.where(valid[:, t, None], torch.cat([step, no_start], dim=1), alpha)
        log_lik = torch.logsumexp(alpha, dim=-1)  # (B,)
        n_steps = valid.sum()
        loss = -log_lik.sum() / n_steps

        with torch.no_grad():  # diagnostics: actions and switches under the filtered most likely option
            best = torch.stack(best, dim=1)  # (B, W)
            picked = means.gather(2, best[..., None, None].expand(-1, -1, 1, means.shape[-1]))[:, :, 0]
            mse = (((picked - target) ** 2).mean(-1) * valid).sum() / n_steps
            pairs = valid[:, 1:] & valid[:, :-1]
            switches = ((best[:, 1:] != best[:, :-1]) & pairs).sum() / pairs.sum().clamp(min=1)
            usage = torch.bincount(best[valid], minlength=k).float()
            usage = usage / usage.sum()
            entropy = -(usage * usage.clamp(min=1e-9).log()).sum()
        return loss, {
            "nll_per_step": loss.item(),
            "action_mse": mse.item(),
            "switch_rate": switches.item(),
            "option_usage_entropy": entropy.item(),
        }

    # ------------------------------------------------------------------ inference
    def reset(self):
        """Forget the previous option (call at every episode start)."""
        self._prev_option: Tensor | None = None
        self._goal: Tensor | None = None  # (B, d) goal token of each env's task, read at the episode start

    @torch.inference_mode()
    def predict_action_chunk(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        """The action of the option this observation implies, for every env: (B, 1, action_dim). Changes
        nothing: the option advances only in `select_action`."""
        return self._step(batch, commit=False)

    def _step(self, batch: dict[str, Tensor], commit: bool) -> Tensor:
        first = next(iter(observation_inputs(batch).values()))
        b, device = first.shape[0], first.device
        if self._prev_option is None or self._prev_option.shape[0] != b:
            prev = torch.full((b,), self.config.num_options, dtype=torch.long, device=device)
            goal = self.goal(batch, b, device)
        else:
            prev, goal = self._prev_option, self._goal
        tokens = self._encode(batch, (b,), goal)  # (B, d)
        log_trans = self._transition_logp(tokens)  # (B, K+1, K)
        option = log_trans[torch.arange(b, device=device), prev].argmax(-1)
        if commit:
            self._prev_option, self._goal = option, goal
        means = self._action_means(tokens)  # (B, K, A)
        return means[torch.arange(b, device=device), option][:, None]

    @torch.inference_mode()
    def select_action(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        """The next action (B, action_dim), from the option inferred for this step (which it then keeps)."""
        if self.training:  # switching modes walks every module (~0.4 ms), so only when needed
            self.eval()
        return self._step(batch, commit=True)[:, 0]

    def current_options(self) -> list[int]:
        """The option each env is executing (empty before the first step)."""
        return [] if self._prev_option is None else [int(o) for o in self._prev_option]
