"""The default aligner's cost on synthetic episodes of growing length (K skills, kitchen-sized features)."""

import time

import numpy as np

from lerobot_casil.alignment import starts_to_labels
from lerobot_casil.alignment.controller_em import controller_em_align


def cost(lengths: list[int], episodes: int = 10, num_skills: int = 4, seed: int = 0) -> list[dict]:
    """Seconds per episode of the default aligner on synthetic piecewise-linear episodes of T frames."""
    rng = np.random.default_rng(seed)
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
        t0 = time.perf_counter()
        controller_em_align(data, num_skills, action_dim=9)
        sec = (time.perf_counter() - t0) / episodes
        out.append(
            {"T": T, "K": num_skills, "seconds_per_episode": sec, "us_per_frame_skill": 1e6 * sec / (T * num_skills)}
        )
        print(f"[alignment_report] cost {out[-1]}", flush=True)
    return out
