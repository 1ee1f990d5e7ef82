"""casil-annotate's report: skill timelines, the frame-by-skill scores and the boundary tables."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .result import Alignment
from .scoring import boundary_markdown, boundary_statistics, true_starts


def write_report(
    out_dir: Path,
    alignment: Alignment,
    task_priors: dict,
    phases: dict | None,
    heatmap_episodes: int = 4,
    max_timeline_episodes: int = 40,
) -> dict:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    stats = boundary_statistics(alignment, task_priors, phases)
    (out_dir / "boundaries.json").write_text(json.dumps({"aligner": alignment.aligner, "tasks": stats}, indent=2))
    lines = [f"Skill boundaries found by the `{alignment.aligner}` aligner (made by `casil-annotate`).", ""]
    lines += boundary_markdown(stats)
    (out_dir / "boundaries.md").write_text("\n".join(lines))

    eps = sorted(alignment.starts)[:max_timeline_episodes]
    cmap = plt.get_cmap("tab10")
    fig, ax = plt.subplots(figsize=(10, 0.18 * len(eps) * (2 if phases else 1) + 1.6))
    y = 0
    labels, ticks = [], []
    for ep in eps:
        rows = [("aligned", np.array(alignment.starts[ep]))]
        if phases is not None and str(ep) in phases:
            ts = true_starts(phases[str(ep)], len(alignment.starts[ep]))
            if ts is not None:
                rows.append(("true", ts))
        for name, starts in rows:
            bounds = [*starts, alignment.lengths[ep]]
            for k in range(len(starts)):
                ax.barh(
                    y,
                    bounds[k + 1] - bounds[k],
                    left=bounds[k],
                    color=cmap(k % 10),
                    height=0.8,
                    alpha=1.0 if name == "aligned" else 0.55,
                )
            labels.append(f"ep {ep} {name}")
            ticks.append(y)
            y += 1
    ax.set_yticks(ticks, labels, fontsize=6)
    ax.invert_yaxis()
    ax.set_xlabel("frame")
    skills = task_priors[alignment.tasks[eps[0]]]
    fig.legend(
        handles=[plt.Rectangle((0, 0), 1, 1, color=cmap(k % 10)) for k in range(len(skills))],
        labels=skills,
        loc="lower center",
        ncol=2,
        fontsize=7,
    )
    ax.set_title(f"Skill timelines ({alignment.aligner} aligner; faded rows: expert's true phases)", fontsize=9)
    fig.tight_layout(rect=(0, 0.9 / fig.get_figheight(), 1, 1))
    fig.savefig(out_dir / "timelines.png", dpi=120)
    plt.close(fig)

    if alignment.scores:
        shown = eps[:heatmap_episodes]
        fig, axes = plt.subplots(len(shown), 1, figsize=(10, 1.6 * len(shown) + 0.5), squeeze=False)
        for ax, ep in zip(axes[:, 0], shown, strict=True):
            # Per-frame softmax over the skills: log-likelihoods and similarities on one readable [0, 1] scale.
            sc = alignment.scores[ep] - alignment.scores[ep].max(1, keepdims=True)
            sc = np.exp(sc) / np.exp(sc).sum(1, keepdims=True)
            im = ax.imshow(sc.T, aspect="auto", interpolation="nearest", cmap="viridis", vmin=0, vmax=1)
            for s in alignment.starts[ep][1:]:
                ax.axvline(s - 0.5, color="white", linewidth=1)
            ax.set_yticks(range(sc.shape[1]), [t[:28] for t in task_priors[alignment.tasks[ep]]], fontsize=6)
            ax.set_title(
                f"episode {ep}: frame-by-skill scores (softmax over skills per frame); white lines = chosen boundaries",
                fontsize=8,
            )
            fig.colorbar(im, ax=ax, fraction=0.02)
        axes[-1, 0].set_xlabel("frame")
        fig.tight_layout()
        fig.savefig(out_dir / "scores.png", dpi=120)
        plt.close(fig)
    return stats
