"""An aligner's cost on synthetic episodes of growing length (K skills, kitchen-sized features)."""

import time

import numpy as np

from lerobot_casil.alignment import DEFAULT_ALIGNER, AlignmentOptions, TaskEpisodes, make_aligner, starts_to_labels


def cost(lengths: list[int], episodes: int = 10, num_skills: int = 4, seed: int = 0,
         aligner: str = DEFAULT_ALIGNER) -> list[dict]:
    """Seconds per episode of `aligner` on synthetic piecewise-linear episodes of T frames."""
    rng = np.random.default_rng(seed)
    method = make_aligner(aligner, ".", {}, AlignmentOptions())
    out = []
    for T in lengths:
        data = []
        for _ in range(episodes):
            starts = np.concatenate(([0], np.sort(rng.choice(np.arange(1, T), num_skills - 1, replace=False))))
            labels = starts_to_labels(starts, T)
            obs = rng.normal(size=(T, 39))
            gains = rng.normal(size=(num_skills, 39, 9))
            act = np.einsum("td,tda->ta", obs, gains[labels]) + 0.1 * rng.normal(size=(T, 9))
            data.append(np.concatenate([obs, act], axis=1))
        task = TaskEpisodes(list(range(episodes)), data, [np.arange(T) / 10.0] * episodes, 9, None)
        t0 = time.perf_counter()
        method.align(task, [f"skill {k}" for k in range(num_skills)])
        sec = (time.perf_counter() - t0) / episodes
        out.append(
            {"T": T, "K": num_skills, "aligner": aligner, "seconds_per_episode": sec,
             "us_per_frame_skill": 1e6 * sec / (T * num_skills)}
        )
        print(f"[alignment_cost] {out[-1]}", flush=True)
    return out
