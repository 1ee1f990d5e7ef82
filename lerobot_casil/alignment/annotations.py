"""Use subtask annotations a dataset already has (LeRobot's `language_persistent` rows of style `subtask`).

LeRobot 0.6 stores language annotations per frame (`lerobot/datasets/language.py`): every frame of an episode
carries the episode's whole list of persistent rows, and a `subtask` row is active from its `timestamp` until
the next one. `lerobot-annotate`, a person, or `casil-annotate` can have written them.

Their texts are mapped to the task's prior skills: an exact match (ignoring case, spacing and punctuation)
first, otherwise the prior whose text embedding is nearest (the policy's `text_encoder`). Each frame then
carries the prior index of its active subtask, and the monotonic DP picks the ordered K-segment split that
agrees with the most frames, so annotations with a missing, repeated or extra subtask still give K ordered,
non-empty skills. An episode without subtask rows is an error that names it.
"""

from __future__ import annotations

import numpy as np
from lerobot.datasets.language import LANGUAGE_PERSISTENT

from ..priors import slugify
from .monotonic import AlignmentError, monotonic_align
from .registry import register_aligner
from .subtasks import read_subtask_rows


def map_texts_to_priors(texts: list[str], priors: list[str], embed=None) -> dict[str, int]:
    """Prior index for each annotation text: exact (normalised) match, else nearest by `embed` (texts -> unit rows)."""
    exact = {slugify(p): k for k, p in enumerate(priors)}
    mapping, rest = {}, []
    for t in dict.fromkeys(texts):
        if slugify(t) in exact:
            mapping[t] = exact[slugify(t)]
        else:
            rest.append(t)
    if rest:
        if embed is None:
            raise AlignmentError(f"Subtask texts {rest} match no prior skill {priors} and no text encoder was given.")
        sim = np.asarray(embed(rest)) @ np.asarray(embed(priors)).T
        for t, row in zip(rest, sim, strict=True):
            mapping[t] = int(np.argmax(row))
    return mapping


def annotation_align(
    rows: list[list[tuple[float, str]]],
    timestamps: list[np.ndarray],
    priors: list[str],
    episode_ids: list[int],
    embed=None,
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Per episode, the K ordered skill starts that agree best with its subtask rows; returns (starts, scores)."""
    mapping = map_texts_to_priors([t for ep_rows in rows for _, t in ep_rows], priors, embed)
    starts, scores = [], []
    for ep, ep_rows, ts in zip(episode_ids, rows, timestamps, strict=True):
        if not ep_rows:
            raise AlignmentError(
                f"Episode {ep} has no subtask rows in '{LANGUAGE_PERSISTENT}'; annotate it (casil-annotate) or use "
                "another aligner."
            )
        labels = np.full(len(ts), mapping[ep_rows[0][1]])  # frames before the first row: its subtask
        for t0, text in ep_rows:
            labels[ts >= t0 - 1e-4] = mapping[text]
        score = np.zeros((len(ts), len(priors)))
        score[np.arange(len(ts)), labels] = 1.0
        starts.append(monotonic_align(score))
        scores.append(score)
    return starts, scores


@register_aligner
class AnnotationsAligner:
    name = "annotations"

    def __init__(self, root, features, options):
        self.rows = read_subtask_rows(root, features)  # small: one list of rows per episode
        self.text_encoder = options.text_encoder

    def cache_settings(self, episode_ids):
        return {"text_encoder": self.text_encoder, "rows": {str(ep): self.rows.get(ep, []) for ep in episode_ids}}

    def align(self, task, skills):
        from ..text import embed_texts

        def embed(texts):
            return embed_texts(texts, self.text_encoder).numpy()

        rows = [self.rows.get(ep, []) for ep in task.episode_ids]
        return annotation_align(rows, task.timestamps, skills, task.episode_ids, embed)
