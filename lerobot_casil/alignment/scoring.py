"""Scoring an alignment against a scripted expert's true phases, and per-skill boundary statistics.

`casil-collect` writes the expert's phase of every frame into `<dataset>/expert_phases.json` ({episode index:
[phase, ...]}, the phase being the position of the skill in the episode's prior). No training code reads it:
it only scores aligners (casil-annotate's report, the checkpoint's alignment summary, the model card) and
gives oracle labels (`casil-annotate --from-expert-phases`). Real demonstrations have no such file.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .monotonic import starts_to_labels
from .result import Alignment

PHASES_FILENAME = "expert_phases.json"


def read_expert_phases(root: str | Path) -> dict | None:
    """The dataset's `expert_phases.json`, or None when it has none."""
    path = Path(root) / PHASES_FILENAME
    return json.loads(path.read_text()) if path.is_file() else None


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
