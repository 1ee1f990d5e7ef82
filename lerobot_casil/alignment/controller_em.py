"""The `controller_em` aligner (the offline default): where the mapping from what is seen to what is done changes.

Each skill is modelled as its own linear-Gaussian controller, a_t ~ N(W_k [s_t; phi(s_t); 1], diag(v_k)), over
standardised observations s_t (state and environment state), fixed random Fourier features phi(s_t) of them,
and actions a_t, shared across all demos of a task. Viterbi EM: segment every demo with the monotonic DP under
the current controllers, refit each controller by ridge regression on its frames, repeat until the
segmentation stops changing. This is hierarchical BC's skill-conditioned action likelihood, constrained to the
priors' order and count.

Three additions, each switched on by the data:
- an *event term* when the dataset has an `observation.environment_state`: skills named by humans are
  goal-directed ("Open the microwave."), so all the motion of an object that is otherwise still belongs to one
  skill, and EM learns which (`event_features`, `_event_scores`);
- a *boundary search* over whole-dataset boundary shifts after EM, where such object motion can anchor every
  boundary (`_boundary_search`);
- elsewhere, if nearest-neighbour controllers (`_NeighbourModel`) predict held-out actions better than the
  linear ones, EM and the same search continue under them (`_neighbour_refinement`).

What each piece was measured to do, and what was tried and dropped, is in docs/history.md.
"""

from __future__ import annotations

import logging

import numpy as np

from .monotonic import AlignmentError, resegment, starts_to_labels
from .registry import DEFAULT_NEIGHBOURS, register_aligner
from .uniform import uniform_starts

logger = logging.getLogger(__name__)


def event_features(
    episodes: list[np.ndarray], num_skills: int, columns: tuple[int, int], rest_tol: float = 0.01
) -> list[np.ndarray] | None:
    """Per-frame motion of the *event dims* of the environment state, or None when there are none.

    `columns` (start, stop) are the environment-state columns of each (T_i, D) episode. An event dim is one
    that is still most of the time and moves now and then: it changes (by more than `rest_tol` of its range
    over the task's demos) in fewer than 1 / (2 K) of the frames, i.e. for less than half of an average
    skill. Objects a skill acts on (a microwave door, a light switch) are such dims; dims that move with the
    robot (an object's position relative to the gripper) or all the time (a carried block, simulator jitter)
    are not, and fixed dims (goal or landmark positions) never move. Returns, per episode, the (T_i, E)
    absolute frame-to-frame change of the E event dims, each divided by its mean total change per episode
    (so every object weighs about the same, whatever its units)."""
    start, stop = columns
    raw = [x[:, start:stop] for x in episodes]
    allr = np.concatenate(raw)
    span = allr.max(0) - allr.min(0)
    deltas = [np.abs(np.diff(r, axis=0, prepend=r[:1])) for r in raw]
    moving = (np.concatenate(deltas) > rest_tol * span).mean(0)
    keep = (moving > 0) & (moving < 1.0 / (2 * num_skills))
    if not keep.any():
        return None
    total = np.mean([d[:, keep].sum(0) for d in deltas], axis=0)
    return [d[:, keep] / total for d in deltas]


def _event_scores(
    events: list[np.ndarray], starts: list[np.ndarray], num_skills: int, given: str, alpha: float = 0.01
) -> list[np.ndarray]:
    """(T_i, K) log-probabilities, per frame, of its object motion under each skill.

    `owned[k, d]` is the motion of event dim d that falls in skill k under the current segmentation (plus
    `alpha`). A frame scores sum_d e_td log p, with p = p(k | d) for `given="dim"` (which skill owns each
    object) or p = p(d | k) for `given="skill"` (which objects each skill moves). p(d | k) = p(k | d) p(d) /
    p(k) adds a pull towards skills that own little motion, so it also separates two objects that one skill
    has taken, but it is slow to leave equal segments; controller_em therefore converges under p(k | d) first
    and then refines under p(d | k). Frames where nothing moves score 0 for every skill."""
    owned = np.full((num_skills, events[0].shape[1]), alpha)
    for e, s in zip(events, starts, strict=True):
        labels = starts_to_labels(s, len(e))
        for k in range(num_skills):
            owned[k] += e[labels == k].sum(0)
    log_p = np.log(owned / owned.sum(0 if given == "dim" else 1, keepdims=True))
    return [e @ log_p.T for e in events]


def controller_em_align(
    episodes: list[np.ndarray],
    num_skills: int,
    action_dim: int,
    max_iters: int = 30,
    ridge: float = 0.1,
    init_starts: list[np.ndarray] | None = None,
    var_floor: float = 0.05,
    event_columns: tuple[int, int] | None = None,
    event_weight: float = 20.0,
    random_features: int = 128,
    feature_bandwidth: float = 2.0,
    search: bool | None = None,
    neighbours: int = DEFAULT_NEIGHBOURS,
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Viterbi-EM alignment with one linear-Gaussian controller per skill (see the module docstring).

    Returns the start frames and the final (T_i, K) per-frame scores the segmentation maximised (action
    log-likelihoods, plus `event_weight` x the event term when there is one).

    Args:
        episodes: (T_i, D) frames whose last `action_dim` columns are the actions.
        ridge: ridge penalty per frame of a segment; much smaller values over-fit short skills.
        init_starts: where EM starts (default: equal segments); a diagnostic, e.g. to start from known phases.
        var_floor: the smallest residual variance of a controller, in standardised action units. Without a
            real floor a skill that covers a few frames fits them almost exactly and claims a large likelihood,
            which pulls boundaries towards short, over-fitted segments.
        event_columns: (start, stop) of the environment-state columns in `episodes`; adds the event term of
            `event_features` / `_event_scores` with weight `event_weight` (per unit of normalised object
            motion: an object's whole motion in one episode is one unit).
        random_features: that many fixed random Fourier features cos(s P / bandwidth + phase) of the
            standardised observation join each controller's input (0: linear controllers), so a controller can
            be a smooth nonlinear map (a linear map of the state cannot steer through a maze's walls) while
            keeping its closed-form ridge fit. `feature_bandwidth` is in observation standard deviations.
        search: after EM, look for better segmentations by shifting one boundary in every episode at once
            (`_boundary_search`; False: EM's result). None (default): only when the task has at least K event
            dims, so object motion can anchor every boundary; without that evidence the controllers'
            likelihood alone can prefer wrong segmentations.
        neighbours: where the automatic choice (`search=None`) does not run the search, try nearest-neighbour
            controllers with this many neighbours (`_NeighbourModel`; 0: never). If one of them predicts
            held-out actions better than the linear controllers at EM's segmentation (actions that are a
            piecewise function of the state, such as saturated steering towards the next cell of a path, which
            no smooth map fits), EM and the boundary search continue under it. Above MAX_SEARCH_EPISODES
            episodes the search runs on a subset (see `_neighbour_refinement`).
    """
    if action_dim <= 0:
        raise ValueError("the controller_em aligner needs the dataset's 'action' column")
    for i, x in enumerate(episodes):
        if len(x) < num_skills:
            raise AlignmentError(f"episode {i} has {len(x)} frames, fewer than its {num_skills} skills")
    model = _ControllerModel(
        episodes,
        num_skills,
        action_dim,
        ridge,
        var_floor,
        event_columns,
        event_weight,
        random_features,
        feature_bandwidth,
    )
    starts = init_starts if init_starts is not None else [uniform_starts(len(x), num_skills) for x in episodes]
    starts, scores = model.viterbi_em(starts, max_iters)
    automatic = search is None
    if automatic:
        search = model.events is not None and model.events[0].shape[1] >= num_skills
    if search:
        return _boundary_search(model, starts, scores)
    if automatic and neighbours > 0 and len(episodes) >= 4:
        refined = _neighbour_refinement(model, episodes, starts, neighbours, var_floor, event_columns)
        if refined is not None:
            return refined
    return starts, scores


MAX_NEIGHBOUR_DIMS = 16  # inputs with more columns are not tried by _neighbour_refinement
MAX_SEARCH_EPISODES = 50  # the neighbour search runs on at most this many episodes (see _neighbour_refinement)


def _neighbour_refinement(model, episodes, starts, neighbours, var_floor, event_columns):
    """EM and the boundary search under nearest-neighbour controllers, if they predict held-out actions better
    than `model`'s linear ones at `starts`; else None. Inputs tried: the robot state alone (the columns before
    the environment state) and the whole observation (the environment state can be irrelevant and only dilute
    the distances, like maze's landmarks, or essential, like fetch's block), each if it has at most
    MAX_NEIGHBOUR_DIMS columns."""
    action_dim = model.act[0].shape[1]
    observed = [x[:, :-action_dim] for x in episodes]
    inputs = {"observation": observed}
    if event_columns is not None and event_columns[0] > 0:
        inputs["robot state"] = [o[:, : event_columns[0]] for o in observed]
    # Nearest neighbours mean little in many dimensions, and k-d trees then degrade to brute force.
    inputs = {name: x for name, x in inputs.items() if x[0].shape[1] <= MAX_NEIGHBOUR_DIMS}
    if not inputs:
        return None
    linear_error = model.held_out_error(starts)
    best, best_error, best_name = None, linear_error, None
    for name, columns in inputs.items():
        candidate = _NeighbourModel(columns, model.act, model.num_skills, neighbours, var_floor)
        error = candidate.held_out_error(starts)
        if error < best_error:
            best, best_error, best_name = candidate, error, name
    if best is None:
        return None
    logger.info(
        f"controller_em: {neighbours}-nearest-neighbour controllers on the {best_name} predict held-out actions "
        f"better than linear ones (squared error {best_error:.3f} vs {linear_error:.3f}); refining with them"
    )
    if len(episodes) <= MAX_SEARCH_EPISODES:
        return _neighbour_search(best, starts)
    # The search's cost grows with the episodes (every move refits and rescores them all): search on an evenly
    # spread subset, then segment the other episodes with controllers fitted on the subset's frames.
    sub = np.unique(np.linspace(0, len(episodes) - 1, MAX_SEARCH_EPISODES).round().astype(int))
    rest = np.setdiff1d(np.arange(len(episodes)), sub)
    obs, act = [best.obs[i] for i in sub], [model.act[i] for i in sub]
    subset = _NeighbourModel(obs, act, model.num_skills, neighbours, var_floor)
    sub_starts, _ = _neighbour_search(subset, [starts[i] for i in sub])
    starts = list(starts)
    for i, st in zip(sub, sub_starts, strict=True):
        starts[i] = st
    starts, _ = best.viterbi_em(starts, 30, folds=[(sub, rest)])  # only `rest` is re-segmented
    return starts, best.scores(starts)


MIN_SKILL_FRACTION = 1 / 3  # the neighbour search keeps every skill at least this x the mean skill length


def _neighbour_search(model: _NeighbourModel, starts):
    """EM, the boundary search and EM again under `model`. The search may not shrink a skill below
    MIN_SKILL_FRACTION of the mean skill length: a nearest-neighbour controller can cover two legs of a tour
    as well as one (they lie in different parts of the state space), so with few demos its likelihood can prefer
    a segmentation where one named skill shrinks to a few frames and the next takes over its leg."""
    starts, scores = model.viterbi_em(starts, 30)
    starts, scores = _boundary_search(model, starts, scores, min_fraction=MIN_SKILL_FRACTION)
    return model.viterbi_em(starts, 30)  # the search's moves ran only a few EM iterations


class _ControllerModel:
    """controller_em's model of one task's demos: standardised observations (plus random features), actions,
    event dims; fits controllers to a segmentation and scores frames."""

    def __init__(
        self,
        episodes,
        num_skills,
        action_dim,
        ridge,
        var_floor,
        event_columns,
        event_weight,
        random_features,
        bandwidth,
    ):
        self.num_skills, self.ridge, self.var_floor, self.event_weight = num_skills, ridge, var_floor, event_weight
        allx = np.concatenate(episodes)
        mu, sd = allx.mean(0), allx.std(0) + 1e-6
        feats = [(x - mu) / sd for x in episodes]
        observed = [f[:, :-action_dim] for f in feats]
        parts = [observed]
        if random_features > 0:
            rng = np.random.default_rng(0)  # fixed: the same features, hence the same alignment, every run
            proj = rng.normal(size=(observed[0].shape[1], random_features)) / bandwidth
            phase = rng.uniform(0.0, 2.0 * np.pi, random_features)
            scale = np.sqrt(2.0 / observed[0].shape[1])
            parts.append([scale * np.cos(o @ proj + phase) for o in observed])
        parts.append([np.ones((len(o), 1)) for o in observed])
        self.obs = [np.concatenate(p, axis=1) for p in zip(*parts, strict=True)]
        self.act = [f[:, -action_dim:] for f in feats]
        self.events = event_features(episodes, num_skills, event_columns) if event_columns is not None else None

    def fit(self, starts, episodes=None) -> list[tuple[np.ndarray, np.ndarray]]:
        """Ridge-fit one controller (weights, residual variance) per skill on `episodes` (default: all)."""
        episodes = range(len(self.obs)) if episodes is None else episodes
        eye = np.eye(self.obs[0].shape[1])
        controllers = []
        for k in range(self.num_skills):
            bounds = {i: (list(starts[i]) + [len(self.obs[i])])[k : k + 2] for i in episodes}
            o_k = np.concatenate([self.obs[i][b0:b1] for i, (b0, b1) in bounds.items()])
            a_k = np.concatenate([self.act[i][b0:b1] for i, (b0, b1) in bounds.items()])
            w = np.linalg.solve(o_k.T @ o_k + self.ridge * len(o_k) * eye, o_k.T @ a_k)
            controllers.append((w, np.maximum((a_k - o_k @ w).var(0), self.var_floor)))
        return controllers

    def action_scores(self, controllers, episodes=None) -> list[np.ndarray]:
        episodes = range(len(self.obs)) if episodes is None else episodes
        return [
            np.stack(
                [-0.5 * (((self.act[i] - self.obs[i] @ w) ** 2) / v + np.log(v)).sum(1) for w, v in controllers], axis=1
            )
            for i in episodes
        ]

    def viterbi_em(self, starts, max_iters):
        """EM to convergence (or `max_iters`) under each event model in turn (see _event_scores)."""
        for given in ("dim", "skill") if self.events is not None else (None,):
            for _ in range(max_iters):
                scores = self.action_scores(self.fit(starts))
                if given is not None:
                    event_scores = _event_scores(self.events, starts, self.num_skills, given)
                    scores = [sc + self.event_weight * ev for sc, ev in zip(scores, event_scores, strict=True)]
                starts, converged = resegment(starts, scores)
                if converged:
                    break
        return starts, scores

    def held_out_error(self, starts) -> float:
        """Mean squared error (standardised action units) of each frame's action predicted by its skill's
        controller fitted on the other half of the episodes."""
        errors = []
        for train, test in _halves(len(self.obs)):
            controllers = self.fit(starts, train)
            for i in test:
                w = np.stack([c[0] for c in controllers])[starts_to_labels(starts[i], len(self.obs[i]))]
                errors.append(((self.act[i] - np.einsum("to,toa->ta", self.obs[i], w)) ** 2).mean(1))
        return float(np.concatenate(errors).mean())

    def held_out_objective(self, starts) -> float:
        """How well a segmentation explains the demos: each frame's action log-likelihood under its skill's
        controller fitted on the *other* half of the episodes (even / odd), plus `event_weight` x its object
        motion's log p(d | k). Held out, so that flexible controllers cannot buy likelihood by over-fitting
        (in-sample, wrong segmentations of few demos can score higher than the truth)."""
        total = 0.0
        for train, test in _halves(len(self.obs)):
            controllers = self.fit(starts, train)
            for i, sc in zip(test, self.action_scores(controllers, test), strict=True):
                total += sc[np.arange(len(sc)), starts_to_labels(starts[i], len(sc))].sum()
        if self.events is not None:
            for st, ev in zip(starts, _event_scores(self.events, starts, self.num_skills, "skill"), strict=True):
                total += self.event_weight * ev[np.arange(len(ev)), starts_to_labels(st, len(ev))].sum()
        return float(total)


def _halves(num_episodes: int):
    """(train, test) episode indices for two-fold cross-fitting: odd -> even, even -> odd (none if < 2)."""
    return _cross_folds(num_episodes, 2)


def _cross_folds(num_episodes: int, num_folds: int):
    """(train, test) episode indices for k-fold cross-fitting: fold f tests the episodes i with i % k == f and
    trains on the rest (k: `num_folds`, at most the number of episodes; none if fewer than 2 episodes)."""
    index = np.arange(num_episodes)
    num_folds = min(num_folds, num_episodes)
    for fold in range(num_folds):
        train, test = index[index % num_folds != fold], index[index % num_folds == fold]
        if len(train) and len(test):
            yield train, test


# The neighbour controllers' cross-fitting folds. Each frame's neighbours come from the other folds' episodes, so
# more folds mean denser neighbours, which matters most with few demos.
NEIGHBOUR_FOLDS = 5


class _NeighbourModel:
    """Each skill as a nearest-neighbour controller: a frame's action is predicted by the mean action of the
    `neighbours` frames nearest to it (standardised inputs) that the segmentation gives that skill in the
    episodes of the *other* NEIGHBOUR_FOLDS - 1 folds, with a per-skill diagonal Gaussian residual (variance at
    least `var_floor`). Always cross-fitted: a frame is never its own neighbour, so a skill cannot claim frames
    just by having memorised them. It has `_ControllerModel`'s search interface (`viterbi_em`,
    `held_out_objective`)."""

    def __init__(self, inputs, act, num_skills, neighbours, var_floor):
        allx = np.concatenate(inputs)
        mu, sd = allx.mean(0), allx.std(0) + 1e-6
        self.obs = [(x - mu) / sd for x in inputs]
        self.act, self.num_skills, self.neighbours, self.var_floor = act, num_skills, neighbours, var_floor

    def _residuals(self, starts, folds=None) -> list[np.ndarray]:
        """Per episode, (T_i, K, A): each frame's action minus its prediction under each skill, predicted from
        the `train` episodes of each (train, test) fold (default: NEIGHBOUR_FOLDS folds); episodes in no test set
        are left unfilled."""
        from scipy.spatial import cKDTree

        labels = [starts_to_labels(s, len(o)) for s, o in zip(starts, self.obs, strict=True)]
        out = [np.empty((len(o), self.num_skills, a.shape[1])) for o, a in zip(self.obs, self.act, strict=True)]
        for train, test in self._folds(folds):
            query = np.concatenate([self.obs[i] for i in test])
            cuts = np.cumsum([len(self.obs[i]) for i in test])[:-1]
            for k in range(self.num_skills):
                x_k = np.concatenate([self.obs[i][labels[i] == k] for i in train])
                a_k = np.concatenate([self.act[i][labels[i] == k] for i in train])
                _, near = cKDTree(x_k).query(query, k=min(self.neighbours, len(x_k)), workers=-1)
                predicted = a_k[near.reshape(len(query), -1)].mean(1)
                for i, part in zip(test, np.split(predicted, cuts), strict=True):
                    out[i][:, k] = self.act[i] - part
        return out

    def scores(self, starts, folds=None) -> list[np.ndarray]:
        """(T_i, K) log-likelihoods; each fold's residual variances come from that fold's own held-out
        predictions."""
        residuals = self._residuals(starts, folds)
        out: list[np.ndarray] = [np.empty(0)] * len(residuals)
        for _, test in self._folds(folds):
            labels = [starts_to_labels(starts[i], len(residuals[i])) for i in test]
            own = np.concatenate([residuals[i][np.arange(len(lab)), lab] for i, lab in zip(test, labels, strict=True)])
            flat = np.concatenate(labels)
            var = np.stack([np.maximum((own[flat == k] ** 2).mean(0), self.var_floor) for k in range(self.num_skills)])
            for i in test:
                out[i] = -0.5 * ((residuals[i] ** 2) / var[None] + np.log(var[None])).sum(2)
        return out

    def _folds(self, folds):
        return list(_cross_folds(len(self.obs), NEIGHBOUR_FOLDS)) if folds is None else folds

    def viterbi_em(self, starts, max_iters, folds=None):
        """EM to convergence (or `max_iters`); with `folds`, only their test episodes are re-segmented."""
        tested = [i for _, test in self._folds(folds) for i in test]
        starts = list(starts)
        for _ in range(max_iters):
            scores = self.scores(starts, folds)
            new, converged = resegment([starts[i] for i in tested], [scores[i] for i in tested])
            for i, st in zip(tested, new, strict=True):
                starts[i] = st
            if converged:
                break
        return starts, scores

    def held_out_objective(self, starts) -> float:
        """Summed log-likelihood of every frame under its skill (all held out, see the class docstring)."""
        pairs = zip(self.scores(starts), starts, strict=True)
        return float(sum(sc[np.arange(len(sc)), starts_to_labels(st, len(sc))].sum() for sc, st in pairs))

    def held_out_error(self, starts) -> float:
        """Mean squared error (standardised action units) of each frame's action under its skill."""
        pairs = zip(self._residuals(starts), starts, strict=True)
        errors = [(r[np.arange(len(r)), starts_to_labels(st, len(r))] ** 2).mean(1) for r, st in pairs]
        return float(np.concatenate(errors).mean())


SHIFTS = (-0.375, -0.25, -0.125, -0.0625, 0.0625, 0.125, 0.25, 0.375)  # of the mean skill length


def _boundary_search(
    model: _ControllerModel, starts, scores, em_iters: int = 3, max_moves: int = 30, min_fraction: float = 0.0
):
    """Greedy search over whole-dataset boundary shifts, scored by `model.held_out_objective`.

    Viterbi EM moves boundaries frame by frame with the controllers fitted to the current segmentation, so a
    boundary that sits a whole sub-motion away from where it should be (e.g. one object's whole motion given to
    the next skill) stays there: moving it makes sense only once the controllers are refitted. Each move shifts
    boundary k in every episode by the same fraction of the mean skill length (SHIFTS), runs `em_iters` of EM
    from there, and is kept if it scores best of all moves and better than the current segmentation; it stops
    when no move helps (or after `max_moves`). Moves after which some skill's mean length (over the episodes)
    is below `min_fraction` x the mean skill length are not taken."""
    num_skills = model.num_skills
    mean_len = np.mean([len(o) for o in model.obs]) / num_skills
    shifts = sorted({int(np.sign(f) * max(1, round(abs(f) * mean_len))) for f in SHIFTS})
    current = model.held_out_objective(starts)
    for _ in range(max_moves):
        best = None
        for k in range(1, num_skills):
            for d in shifts:
                moved = []
                for st, o in zip(starts, model.obs, strict=True):
                    st = st.copy()
                    upper = st[k + 1] - 1 if k + 1 < num_skills else len(o) - 1
                    st[k] = np.clip(st[k] + d, st[k - 1] + 1, upper)
                    moved.append(st)
                cand, cand_scores = model.viterbi_em(moved, em_iters)
                lengths = np.mean([np.diff(np.r_[st, len(o)]) for st, o in zip(cand, model.obs, strict=True)], 0)
                if lengths.min() < min_fraction * mean_len:
                    continue  # a named skill shrinking to a blip (see _neighbour_search)
                value = model.held_out_objective(cand)
                if value > current and (best is None or value > best[0]):
                    best = (value, cand, cand_scores, k, d)
        if best is None:
            break
        current, starts, scores = best[0], best[1], best[2]
        logger.info(f"controller_em search: boundary {best[3]} moved {best[4]:+d} frames, objective {current:.1f}")
    return starts, scores


@register_aligner
class ControllerEMAligner:
    name = "controller_em"

    def __init__(self, root, features, options):
        if options.neighbours < 0:
            raise ValueError(f"neighbours must be >= 0, got {options.neighbours}")
        self.neighbours = options.neighbours

    def cache_settings(self, episode_ids):
        return {"neighbours": self.neighbours}

    def align(self, task, skills):
        return controller_em_align(
            task.frames, len(skills), task.action_dim, event_columns=task.env_columns, neighbours=self.neighbours
        )
