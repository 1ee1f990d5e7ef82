"""Configuration of the CasIL policy (`--policy.type=casil`)."""

from dataclasses import dataclass, field

from lerobot_casil.alignment import ALIGNER_TYPES, DEFAULT_ALIGNER, DEFAULT_CLIP_MODEL, DEFAULT_NEIGHBOURS
from lerobot_casil.policies.common.config import CommonPolicyConfig
from lerobot_casil.policies.common.registry import register_policy_type
from lerobot_casil.priors import skill_index
from lerobot_casil.text import MINILM_ID


TERMINATION_INPUTS = ("history", "state")
ACTION_INPUTS = ("history", "state")
STEP_POSITIONS = ("skill", "window")


@register_policy_type("casil")
@dataclass
class CasILConfig(CommonPolicyConfig):
    """Configuration for CasIL: a cognition generator choosing skills and a skill-conditioned low-level policy.

    Defaults follow the paper's hyperparameter table where it gives one (image embedding 128, text embedding 256,
    transformer 2 layers / dim 128 / 4 heads, dropout 0.1, Adam at lr 5e-4 with warm-up), sized to train on a
    CPU; the paper's 2048-d LSTM memory is 128 here.

    Args:
        history_length: The window (in steps) the low-level transformer and the cognition generator read:
            the current step and up to `history_length - 1` earlier ones. The generator reads only the current
            skill's steps; the low level reads earlier skills' steps too, unless `skill_local_history`.
        priors_path: Cognition-prior file or folder (format and task matching: `lerobot_casil/priors.py`).
            None: `<dataset root>/cognition_priors/`, where `casil-collect` writes them.
        task_priors: {task string: [skill text, ...]}, filled from the prior files when training starts and
            saved with the checkpoint, so evaluation and `from_pretrained` need no prior files. Leave empty for
            lerobot-train. A policy built from its config alone (no dataset, as LeRobot's tooling does) takes
            its tasks and skills from here, else from `priors_path`'s files (each with a `# task:` header),
            else it is one task, "Do the task.", with one skill; the texts are embedded when it is built.
        extra_priors_path: Prior files (each with a `# task: <task string>` header) of tasks a *trained* policy
            should also run, added when the checkpoint is loaded: `lerobot-eval --policy.path=CKPT
            --policy.extra_priors_path=DIR` evaluates it on tasks (e.g. a new order of known skills) it was never
            trained on, from their priors alone. The texts are embedded with `text_encoder`.
        text_encoder: Text model for the goal and skill texts: a Hub id or local folder of a `transformers`
            text model, or "hashing" (built-in, no weights, no semantics). Used only when training starts;
            the embeddings are stored in the checkpoint.
        text_feature_dim: Width of the stored text embeddings; filled when training starts.
        aligner: How training demos are split into the prior skills: "hierarchical_hmm" (default, offline,
            from the demos' states and actions), "controller_em", "hmm", "uniform" (`lerobot_casil/alignment/`), "clip"
            (the paper's: a CLIP-style model scores frames against the prior texts; needs camera images) or
            "annotations" (the dataset's own LeRobot `subtask` rows, e.g. written by `casil-annotate`).
        alignment_model: CLIP-style checkpoint (Hub id or local folder; CLIP, SigLIP, ...) of the "clip" aligner.
        alignment_camera: Image feature the "clip" aligner looks at (None: the dataset's first camera).
        alignment_neighbours: Neighbours per prediction of the "controller_em" aligner's nearest-neighbour
            refinement, which it runs by itself where nearest-neighbour controllers predict the demos' actions
            better than linear ones (actions that are a piecewise function of the state); 0 turns it off.
        use_alignment_cache: Reuse a cached alignment of the same data, priors and aligner settings.
        text_embed_dim: Width text embeddings are projected to (by a GLU) before they are used.
        lstm_hidden_dim: Hidden size of the LSTM that embeds the option chain (the paper's "memory").
        low_level_n_layers / low_level_dim_feedforward: Size of the low level's transformer alone (the
            cognition generator keeps `n_layers` / `dim_feedforward`). None (default): the shared size. The
            low level is the network that turns observations into actions, so this grows it alone, e.g. to
            flat BC's size (4 / 1536) for tasks that hinge on precise contacts.
        max_skill_steps: Largest in-skill step index that gets its own position embedding (later steps share
            the last one).
        cognition_weight: epsilon of the paper: weight of the cognition cross-entropy. 0 gives "CasIL w/o
            Cognition": options are latent, chosen by straight-through Gumbel-softmax and learned only
            through the action loss (the aligned segments still decide when options switch); the cognition
            loss and accuracy are still reported.
        termination_weight: Weight of the remaining-duration regression (low level) and the skill-duration
            regression (cognition generator), both needed at run time to end skills.
        termination_overshoot: Frames past each skill's end on which the low level also learns that skill's
            termination ("0 steps left"): half the samples in the first this-many frames of a skill are
            conditioned on the previous skill instead, so a skill at run time still ends when it slightly
            misses its end state. 0: off (the low level sees only the frames inside each skill).
        chain_dropout: Probability, per training sample, of hiding the option chain from the generator (a
            learned "chain unknown" query, every prior slot's status unknown: not the same input as "nothing
            run yet"), so it also learns to recognise the skill from the observations and the goal.
        gumbel_temperature: Temperature of the straight-through Gumbel-softmax (w/o-cognition mode).
        termination_input: What the low level's steps-left head reads. "history" (default): the causal
            transformer's output at the current step, which sees the skill's steps so far and their in-skill
            positions, so it can predict the end by counting steps. "state": only the skill (option and goal)
            and the current observation, through a small MLP, so the estimate must come from how far the state
            is from the skill's end state and rises again if something undoes the skill's progress. The
            action head reads what `action_input` says.
        action_input: What the low level's action head reads. "history" (default): the causal transformer's
            output at each step, which sees the window's recent steps. "state": only the skill (option and goal)
            and that step's own observation, through a small MLP, as H-BC's per-option policy reads them: the
            action is a function of the skill and the current observation, and cannot lean on the recent states
            (a copycat that continues what the window shows). The steps-left head, which needs the skill's
            history to tell when it is over, still reads the transformer (with `termination_input="history"`).
        step_positions: The position each step of the low level's history gets. "window" (default): its slot
            in the `history_length`-step window (as flat BC does), so the actions depend on the skill and the
            recent observations, not on the time since the skill started: a skill slowed or undone by a
            disturbance is not driven on by its clock. "skill": its index inside the current skill (0 at the
            skill's first step, up to `max_skill_steps`); the low level then knows how long the skill has run,
            and can learn the demos' timing instead of their reaction to the state (checkpoints written before
            this field existed use it). The cognition generator reads in-skill steps either way.
        termination_clock: The steps-left head also reads how many steps the skill has run (an embedding of the
            in-skill step added to its input), where its input does not already carry it (window positions, or
            `termination_input="state"`): how long a skill has lasted is then evidence that it is over, even
            where the state never reaches the skill's end. The actions never see it. False (default): the head
            judges from the skill's recent observations (a skill whose end state never comes runs until the
            `max_duration_factor` safety net).
        skill_local_history: False (default): the low level's window runs across skill switches (the last
            `history_length` steps of the episode, as flat BC reads them), so the first steps of a skill also
            see how the previous one ended; the option token says which skill to do, the action and steps-left
            losses stay on the current skill's frames, and the cognition generator reads the current skill's
            steps either way. With `mark_earlier_skills` (default) the steps of earlier skills are marked as
            such. True: the paper's skill-local low level, whose window holds only the current skill's steps
            and starts afresh at every switch; where skills are shorter than `history_length` that leaves the
            low level a few steps to read (docs/results/skills.md).
        mark_earlier_skills: Each step of the low level's window carries a learned segment embedding that says
            whether it belongs to the current skill or to an earlier one, so the window runs across switches and
            the low level still knows where its skill began (default True). No effect with
            `skill_local_history=True`, whose window holds only the current skill's steps. False: the steps are
            not marked.
        termination_threshold: At run time a skill ends when the low level predicts fewer than this many
            remaining steps (or fewer than `termination_fraction` of the skill's length, if that is more).
            In steps, so keep it well under the shortest skill: a threshold near the length of a short skill
            ends it too early.
        termination_fraction: The part of the threshold that scales with the skill: a skill also ends when
            the predicted steps left fall below this fraction of its predicted length (steps run so far +
            steps left). The steps-left head is a regression in log(1 + steps), so at the end of a long skill
            it can settle at one or two steps left and never reach `termination_threshold`; the skill then
            runs on into the safety net. 0.02 (default) leaves skills shorter than 25 steps to the fixed
            threshold and lets a 100-step skill end at 2 steps left. 0: the fixed threshold alone.
        max_duration_factor: A skill is also ended after this many times the duration the generator predicted
            for it (a safety net if the termination head never fires).
        stall_patience: The generator's predicted duration H of a skill is its plan, the steps-left head the
            correction: once a skill has run H steps it goes on only while the head's estimate of the steps left
            keeps reaching new lows (the skill still makes progress towards its end state). It ends when that
            estimate has not fallen below its lowest value for this fraction of H (at least 1 step), e.g. a
            push that no longer moves the object, where the head settles at "some steps left" for good. 0: off
            (a stalled skill runs on to the `max_duration_factor` safety net), the default because a head can
            also pause near a skill's end while the state still moves towards it, and the rule then cuts that
            skill short (docs/results/skills.md). A run-time option: it changes no weights, so
            `lerobot-eval --policy.stall_patience=...` applies it to any checkpoint.
        recognise_when_lost: When a skill runs into that safety net, or the last skill of the chain is over
            (the low level predicts it done) while the episode goes on, the generator picks the next skill from
            the current observations and the goal alone (the option chain hidden, as `chain_dropout` trains it
            to), and that slot of the prior and every later one are to do again: the state is not the one the
            chain assumes (e.g. a push undid a grasp). False (default): the chain goes on, and the last skill
            runs until the episode ends.
        skill_order: Run-time steering: skills (texts of the task's priors, or their 0-based indices) to run in
            this order in every episode, replacing the cognition generator's choices; the low level still
            decides when each one ends. Empty (default): the generator decides. From the command line:
            `lerobot-eval --policy.path=... --policy.skill_order='[2,0,1,3]'` (texts in JSON quotes:
            `'["Flip the light switch.", 0]'`). In Python:
            `policy.set_skill(...)` / `policy.set_skill_order([...])`.

        The shared fields (history_length, dim_model, n_heads, n_layers, dim_feedforward, image_embed_dim,
        vision_backbone, dropout, action_loss, optimizer_* and scheduler_*) are documented in
        `lerobot_casil.policies.common.config.CommonPolicyConfig`.
    """

    # Cognition priors and text.
    priors_path: str | None = None
    task_priors: dict[str, list[str]] = field(default_factory=dict)
    extra_priors_path: str | None = None
    text_encoder: str = MINILM_ID
    text_feature_dim: int = 0
    aligner: str = DEFAULT_ALIGNER
    alignment_model: str = DEFAULT_CLIP_MODEL
    alignment_camera: str | None = None
    alignment_neighbours: int = DEFAULT_NEIGHBOURS
    use_alignment_cache: bool = True

    # Architecture (on top of the shared sizes).
    text_embed_dim: int = 256
    lstm_hidden_dim: int = 128
    low_level_n_layers: int | None = None
    low_level_dim_feedforward: int | None = None
    max_skill_steps: int = 512
    skill_local_history: bool = False
    mark_earlier_skills: bool = True

    # Losses.
    cognition_weight: float = 1.0
    termination_weight: float = 0.1
    termination_overshoot: int = 8
    termination_input: str = "history"
    action_input: str = "history"
    step_positions: str = "window"
    termination_clock: bool = False
    chain_dropout: float = 0.2
    gumbel_temperature: float = 1.0

    # Inference.
    termination_threshold: float = 0.5
    termination_fraction: float = 0.02
    max_duration_factor: float = 2.0
    stall_patience: float = 0.0
    recognise_when_lost: bool = False
    skill_order: list[str] = field(default_factory=list)

    @property
    def low_level_size(self) -> tuple[int, int]:
        """(layers, feed-forward width) of the low level's transformer."""
        layers = self.n_layers if self.low_level_n_layers is None else self.low_level_n_layers
        width = self.dim_feedforward if self.low_level_dim_feedforward is None else self.low_level_dim_feedforward
        return layers, width

    @property
    def marks_earlier_skills(self) -> bool:
        """The low level's window holds earlier skills' steps and marks them."""
        return self.mark_earlier_skills and not self.skill_local_history

    def __post_init__(self):
        super().__post_init__()
        if self.aligner not in ALIGNER_TYPES:  # the registry, so an aligner registered by other code counts too
            raise ValueError(f"aligner must be one of {tuple(ALIGNER_TYPES)}, got {self.aligner!r}")
        if self.alignment_neighbours < 0:
            raise ValueError(f"alignment_neighbours must be >= 0 (0: no refinement), got {self.alignment_neighbours}")
        if self.cognition_weight < 0:
            raise ValueError(f"cognition_weight must be >= 0, got {self.cognition_weight}")
        for name in ("low_level_n_layers", "low_level_dim_feedforward"):
            value = getattr(self, name)
            if value is not None and value < 1:
                raise ValueError(f"{name} must be >= 1 (None: the shared size), got {value}")
        if self.termination_overshoot < 0:
            raise ValueError(f"termination_overshoot must be >= 0, got {self.termination_overshoot}")
        if self.termination_input not in TERMINATION_INPUTS:
            raise ValueError(f"termination_input must be one of {TERMINATION_INPUTS}, got {self.termination_input!r}")
        if self.action_input not in ACTION_INPUTS:
            raise ValueError(f"action_input must be one of {ACTION_INPUTS}, got {self.action_input!r}")
        if self.step_positions not in STEP_POSITIONS:
            raise ValueError(f"step_positions must be one of {STEP_POSITIONS}, got {self.step_positions!r}")
        if self.termination_threshold < 0:
            raise ValueError(f"termination_threshold must be >= 0 (steps), got {self.termination_threshold}")
        if not 0.0 <= self.termination_fraction < 1.0:
            raise ValueError(f"termination_fraction must be in [0, 1), got {self.termination_fraction}")
        if self.stall_patience < 0:
            raise ValueError(f"stall_patience must be >= 0 (a fraction of the predicted duration; 0: off), "
                             f"got {self.stall_patience}")
        if not 0.0 <= self.chain_dropout < 1.0:
            raise ValueError(f"chain_dropout must be in [0, 1), got {self.chain_dropout}")
        for task, skills in self.task_priors.items():
            if not skills:
                raise ValueError(f"task_priors[{task!r}] is empty: every task needs at least one skill.")
        self.skill_order = [str(x) for x in self.skill_order]
        for task, skills in self.task_priors.items():
            for x in self.skill_order:
                try:
                    skill_index(skills, x, task)
                except ValueError as e:
                    raise ValueError(f"skill_order entry {x!r}: {e}") from None
