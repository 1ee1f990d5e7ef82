"""`Alignment`: where each prior skill starts in each episode, the output of every aligner."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Alignment:
    """Per-episode skill segmentation. `starts[ep]` holds the K start frames (frame_index) of episode `ep`."""

    starts: dict[int, list[int]]
    lengths: dict[int, int]
    tasks: dict[int, str]
    aligner: str
    scores: dict[int, np.ndarray] | None = None  # (T, K) frame-by-skill scores, when asked for; never cached

    def to_json(self) -> dict:
        return {
            "aligner": self.aligner,
            "episodes": {
                str(ep): {"task": self.tasks[ep], "length": self.lengths[ep], "starts": self.starts[ep]}
                for ep in sorted(self.starts)
            },
        }

    @classmethod
    def from_json(cls, d: dict) -> Alignment:
        eps = {int(k): v for k, v in d["episodes"].items()}
        return cls(
            starts={k: list(map(int, v["starts"])) for k, v in eps.items()},
            lengths={k: int(v["length"]) for k, v in eps.items()},
            tasks={k: v["task"] for k, v in eps.items()},
            aligner=d["aligner"],
        )
