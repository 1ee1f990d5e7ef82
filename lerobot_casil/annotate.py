"""`casil-annotate`: find the prior skills in a dataset's episodes and write them as LeRobot subtask annotations.

    casil-annotate --root DATASET [--priors FILE_OR_DIR] [--aligner controller_em] [--report-dir DIR]
    casil-annotate --root DATASET --from-expert-phases    # a casil-collect dataset's true phases (oracle)

It runs an aligner (`lerobot_casil.alignment`), then writes one `subtask` row per skill into the dataset's
`language_persistent` column (the schema of LeRobot 0.6's `lerobot/datasets/language.py`: every frame of an
episode carries the episode's list of persistent rows, a row is active from its `timestamp` until the next row
of its style), so LeRobot's own tools read them and CasIL can train on them with `--policy.aligner=annotations`.
Persistent rows of other styles (plan, memory, ...) and the `language_events` column are kept as they were.

Writing is all-or-nothing: every new parquet shard and `meta/info.json` is first written completely into a
staging folder beside the dataset, and only then moved over the old files (one rename each); a failure or
Ctrl-C before that leaves the dataset untouched.

It also writes a report (default `outputs/casil_annotate/<dataset folder name>/`): `timelines.png` (each
episode's skills as coloured bars, beside the expert's true phases when the dataset has an
`expert_phases.json`), `scores.png` (the frame-by-skill score matrix the aligner decided on, for a few
episodes, as a softmax over skills per frame: of the standardised cosine similarity for "clip", of the
log-likelihood for the offline aligners), and `boundaries.json` /
`boundaries.md` (per skill: mean start, mean duration and its spread, in frames and % of the episode; and
the error against the true phases when known).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
from pathlib import Path

import numpy as np
from lerobot.datasets.language import LANGUAGE_EVENTS, LANGUAGE_PERSISTENT

from lerobot_casil.alignment import (
    ALIGNERS,
    DEFAULT_CLIP_MODEL,
    Alignment,
    align_dataset,
    load_episode_arrays,
    starts_to_labels,
)
from lerobot_casil.alignment.aligners import DEFAULT_NEIGHBOURS
from lerobot_casil.collect import PHASES_FILENAME  # the expert's phases; only used to score the report
from lerobot_casil.priors import DATASET_PRIORS_DIRNAME, load_task_priors
from lerobot_casil.text import HASHING_ENCODER, MINILM_ID


# ---------------------------------------------------------------------------------------------- writing
def subtask_rows(alignment: Alignment, task_priors: dict[str, list[str]], timestamps: dict) -> dict[int, list]:
    """{episode: [subtask row, ...]}: one row per skill, stamped with its first frame's timestamp."""
    out = {}
    for ep, starts in alignment.starts.items():
        skills = task_priors[alignment.tasks[ep]]
        out[ep] = [
            {
                "role": "assistant",
                "content": skills[k],
                "style": "subtask",
                "timestamp": float(timestamps[ep][s]),
                "camera": None,
                "tool_calls": None,
            }
            for k, s in enumerate(starts)
        ]
    return out


def _persistent_sort_key(row: dict) -> tuple:
    return (float(row["timestamp"]), row.get("style") or "", row.get("role") or "")


def _rewrite_shard(path: Path, new_rows: dict[int, list], out_path: Path) -> None:
    """Write `path` with its subtask rows replaced by `new_rows` (other persistent rows kept) to `out_path`."""
    import pyarrow as pa
    import pyarrow.parquet as pq
    from lerobot.datasets.io_utils import write_table_one_row_group_per_episode

    table = pq.read_table(path)
    episodes = table.column("episode_index").to_pylist()
    old = table.column(LANGUAGE_PERSISTENT).to_pylist() if LANGUAGE_PERSISTENT in table.column_names else None
    per_episode: dict[int, list] = {}
    for i, ep in enumerate(episodes):
        if ep in per_episode:
            continue  # the persistent slice is the same on every frame of an episode
        old_rows = (old[i] or []) if old else []
        if ep in new_rows:
            old_rows = [r for r in old_rows if r.get("style") != "subtask"] + new_rows[ep]
        per_episode[ep] = sorted(old_rows, key=_persistent_sort_key)
    persistent = pa.array([per_episode[ep] for ep in episodes])
    if LANGUAGE_EVENTS in table.column_names:
        events = table.column(LANGUAGE_EVENTS)
    else:
        # Inferred types, as LeRobot's own annotation writer does (pyarrow cannot build its JSON extension type).
        events = pa.array([[] for _ in episodes])
    keep = [n for n in table.column_names if n not in (LANGUAGE_PERSISTENT, LANGUAGE_EVENTS)]
    new_table = pa.Table.from_arrays(
        [table.column(n) for n in keep] + [persistent, events], names=[*keep, LANGUAGE_PERSISTENT, LANGUAGE_EVENTS]
    )
    out_path.parent.mkdir(parents=True, exist_ok=True)
    write_table_one_row_group_per_episode(new_table, out_path)


def write_subtask_annotations(root: str | Path, new_rows: dict[int, list]) -> list[Path]:
    """Replace the `subtask` rows of the episodes in `new_rows`, all shards at once or not at all.

    Returns the files that were replaced.
    """
    root = Path(root)
    shards = sorted((root / "data").rglob("*.parquet"))
    if not shards:
        raise FileNotFoundError(f"No parquet files under {root / 'data'}: is {root} a LeRobotDataset v3 folder?")
    staging = root.parent / f".{root.name}.annotate-{os.getpid()}"
    shutil.rmtree(staging, ignore_errors=True)
    try:
        for shard in shards:
            _rewrite_shard(shard, new_rows, staging / shard.relative_to(root))
        info = json.loads((root / "meta" / "info.json").read_text())
        for column in (LANGUAGE_PERSISTENT, LANGUAGE_EVENTS):
            info["features"].setdefault(column, {"dtype": "language", "shape": [1], "names": None})
        (staging / "meta").mkdir(parents=True, exist_ok=True)
        (staging / "meta" / "info.json").write_text(json.dumps(info, indent=4))
        # Everything is written: move the new files over the old ones (each rename is atomic).
        replaced = []
        for new in sorted(p for p in staging.rglob("*") if p.is_file()):
            target = root / new.relative_to(staging)
            os.replace(new, target)
            replaced.append(target)
        return replaced
    finally:
        shutil.rmtree(staging, ignore_errors=True)


# ---------------------------------------------------------------------------------------------- report
def true_starts(phases: list[int], num_skills: int) -> np.ndarray | None:
    """First frame of each expert phase, or None when the phases are not the K skills in order."""
    phases = np.asarray(phases)
    if len(np.unique(phases)) != num_skills or not np.all(np.diff(phases) >= 0):
        return None
    return np.array([int(np.argmax(phases == k)) for k in range(num_skills)])


def boundary_statistics(alignment: Alignment, task_priors: dict, phases: dict | None) -> dict:
    """Per task and skill: start and duration statistics; error against the true phases when known."""
    out = {}
    for task in sorted(set(alignment.tasks.values())):
        eps = [ep for ep in sorted(alignment.starts) if alignment.tasks[ep] == task]
        skills = task_priors[task]
        starts = np.array([alignment.starts[ep] for ep in eps], dtype=float)
        lengths = np.array([alignment.lengths[ep] for ep in eps], dtype=float)
        ends = np.concatenate([starts[:, 1:], lengths[:, None]], axis=1)
        durations = ends - starts
        rows = []
        for k, skill in enumerate(skills):
            rows.append(
                {
                    "skill": skill,
                    "mean_start": float(starts[:, k].mean()),
                    "mean_start_pct": float(100 * (starts[:, k] / lengths).mean()),
                    "mean_duration": float(durations[:, k].mean()),
                    "std_duration": float(durations[:, k].std()),
                }
            )
        entry = {"episodes": len(eps), "mean_length": float(lengths.mean()), "skills": rows}
        if phases is not None:
            acc, err, err_pct = [], [], []
            for ep in eps:
                true = np.asarray(phases[str(ep)])
                ts = true_starts(true, len(skills))
                if ts is None:
                    continue
                pred = np.array(alignment.starts[ep])
                acc.append(float((starts_to_labels(pred, len(true)) == true).mean()))
                e = float(np.abs(ts[1:] - pred[1:]).mean()) if len(skills) > 1 else 0.0
                err.append(e)
                err_pct.append(100 * e / len(true))
            if acc:
                entry.update(
                    frame_accuracy=float(np.mean(acc)),
                    boundary_error_frames=float(np.mean(err)),
                    boundary_error_pct=float(np.mean(err_pct)),
                    scored_episodes=len(acc),
                )
        out[task] = entry
    return out


def boundary_markdown(stats: dict) -> list[str]:
    """Markdown lines for `boundary_statistics`: per task, the error against the true phases (when known) and
    a table of each skill's mean start and duration. Used by casil-annotate's report and the model card."""
    lines = []
    for task, entry in stats.items():
        lines += [f"**{task}** ({entry['episodes']} episodes, mean length {entry['mean_length']:.1f} frames)", ""]
        if "frame_accuracy" in entry:
            lines += [
                f"Against the expert's true phases ({entry['scored_episodes']} episodes): per-frame skill accuracy "
                f"{100 * entry['frame_accuracy']:.1f} %, mean boundary error {entry['boundary_error_frames']:.2f} "
                f"frames ({entry['boundary_error_pct']:.2f} % of the episode).",
                "",
            ]
        lines += [
            "| skill | mean start (frame) | mean start (% of episode) | mean duration | duration std |",
            "|---|---|---|---|---|",
        ]
        lines += [
            f"| {r['skill']} | {r['mean_start']:.1f} | {r['mean_start_pct']:.1f} % | {r['mean_duration']:.1f} "
            f"| {r['std_duration']:.1f} |"
            for r in entry["skills"]
        ]
        lines.append("")
    return lines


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


# ---------------------------------------------------------------------------------------------- command
def expert_phase_alignment(
    root: Path, episodes: dict[int, dict], tasks: dict[int, str], task_priors: dict, phases: dict | None
) -> Alignment:
    """The expert's true phases as an Alignment (oracle labels); errors name what is missing or inconsistent."""
    if phases is None:
        raise ValueError(
            f"{root / PHASES_FILENAME} does not exist: --from-expert-phases needs a dataset made by casil-collect "
            "(real demonstrations have no true phases; run an aligner instead)."
        )
    starts, lengths, ep_tasks = {}, {}, {}
    for ep, d in episodes.items():
        task = tasks[d["task_index"]]
        k = len(task_priors[task])
        ep_phases = phases.get(str(ep))
        if ep_phases is None or len(ep_phases) != len(d["frames"]):
            raise ValueError(f"{root / PHASES_FILENAME} has no phase for every frame of episode {ep}.")
        s = true_starts(ep_phases, k)
        if s is None:
            raise ValueError(
                f"The expert phases of episode {ep} are not the {k} skills of task {task!r} in order "
                f"(phases seen: {sorted(set(ep_phases))}); they cannot stand for its prior file."
            )
        starts[ep], lengths[ep], ep_tasks[ep] = [int(v) for v in s], len(d["frames"]), task
    return Alignment(starts=starts, lengths=lengths, tasks=ep_tasks, aligner="expert_phases")


def annotate(
    root: str | Path,
    priors: str | Path | None = None,
    aligner: str = "controller_em",
    alignment_model: str = DEFAULT_CLIP_MODEL,
    camera: str | None = None,
    text_encoder: str = MINILM_ID,
    report_dir: str | Path | None = None,
    repo_id: str = "local/annotate",
    from_expert_phases: bool = False,
    neighbours: int = DEFAULT_NEIGHBOURS,
) -> dict:
    """Align, write the subtask rows, write the report; returns the boundary statistics.

    `from_expert_phases`: write the scripted expert's true phases (`expert_phases.json` of a `casil-collect`
    dataset) instead of running an aligner: oracle labels, the upper bound a perfect aligner would give.
    `neighbours`: the controller_em aligner's nearest-neighbour refinement (0: off)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    root = Path(root)
    meta = LeRobotDatasetMetadata(repo_id, root=root)
    tasks = {int(r.task_index): t for t, r in meta.tasks.iterrows()}
    task_priors = load_task_priors(priors or root / DATASET_PRIORS_DIRNAME, list(tasks.values()))
    episodes = load_episode_arrays(root, meta.features)
    phases_path = root / PHASES_FILENAME
    phases = json.loads(phases_path.read_text()) if phases_path.is_file() else None
    if from_expert_phases:
        alignment = expert_phase_alignment(root, episodes, tasks, task_priors, phases)
    else:
        alignment = align_dataset(
            root,
            meta.features,
            tasks,
            task_priors,
            aligner=aligner,
            use_cache=False,
            alignment_model=alignment_model,
            camera=camera,
            text_encoder=text_encoder,
            return_scores=True,
            neighbours=neighbours,
        )
    timestamps = {ep: d["timestamp"] for ep, d in episodes.items()}
    replaced = write_subtask_annotations(root, subtask_rows(alignment, task_priors, timestamps))
    shards = sum(p.suffix == ".parquet" for p in replaced)
    report_dir = Path(report_dir) if report_dir else Path("outputs/casil_annotate") / root.name
    stats = write_report(report_dir, alignment, task_priors, phases)
    print(
        f"casil-annotate: wrote {sum(len(s) for s in alignment.starts.values())} subtask rows for "
        f"{len(alignment.starts)} episodes into {shards} shard(s) of {root} ({alignment.aligner} aligner)"
    )
    for task, entry in stats.items():
        extra = (
            f"; vs expert phases: accuracy {100 * entry['frame_accuracy']:.1f} %, boundary error "
            f"{entry['boundary_error_pct']:.2f} %"
            if "frame_accuracy" in entry
            else ""
        )
        durations = ", ".join(f"{r['mean_duration']:.0f}" for r in entry["skills"])
        print(f"  {task!r}: {entry['episodes']} episodes, mean skill durations [{durations}] frames{extra}")
    print(f"  report: {report_dir}/ (timelines.png, scores.png, boundaries.md)")
    return stats


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="casil-annotate", description=__doc__.split("\n\n")[0])
    p.add_argument("--root", type=Path, required=True, help="LeRobotDataset v3 folder (changed in place)")
    p.add_argument("--repo-id", default="local/annotate", help="repo_id to open the local dataset under")
    p.add_argument(
        "--priors", type=Path, default=None, help=f"prior file or folder (default <root>/{DATASET_PRIORS_DIRNAME})"
    )
    p.add_argument("--aligner", default="controller_em", choices=[a for a in ALIGNERS if a != "annotations"])
    p.add_argument("--alignment-model", default=DEFAULT_CLIP_MODEL, help="CLIP-style model of the clip aligner")
    p.add_argument("--camera", default=None, help="image feature of the clip aligner (default: first camera)")
    p.add_argument("--text-encoder", default=MINILM_ID, help=f"text model, or {HASHING_ENCODER!r}")
    p.add_argument("--report-dir", type=Path, default=None, help="default outputs/casil_annotate/<root name>")
    p.add_argument(
        "--from-expert-phases",
        action="store_true",
        help=f"write the scripted expert's true phases ({PHASES_FILENAME} of a casil-collect dataset) instead of "
        "aligning: oracle labels for benchmarking what perfect alignment gives",
    )
    p.add_argument(
        "--neighbours",
        type=int,
        default=DEFAULT_NEIGHBOURS,
        help="neighbours of controller_em's nearest-neighbour refinement, which runs where it predicts the demos' "
        "actions better than linear controllers (0: off)",
    )
    args = p.parse_args(argv)
    if args.neighbours < 0:
        p.error(f"--neighbours must be >= 0, got {args.neighbours}")
    try:
        annotate(
            args.root,
            args.priors,
            args.aligner,
            args.alignment_model,
            args.camera,
            args.text_encoder,
            args.report_dir,
            args.repo_id,
            args.from_expert_phases,
            args.neighbours,
        )
    except KeyboardInterrupt:
        sys.exit("casil-annotate: interrupted; the dataset was left as it was.")


if __name__ == "__main__":
    main()
