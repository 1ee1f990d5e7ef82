"""`casil-annotate`: find the prior skills in a dataset's episodes and write them as LeRobot subtask annotations.

    casil-annotate --root DATASET [--priors FILE_OR_DIR] [--aligner hierarchical_hmm] [--report-dir DIR]
    casil-annotate --root DATASET --from-expert-phases    # a casil-collect dataset's true phases (oracle)

It runs an aligner (`lerobot_casil.alignment`), then writes one `subtask` row per skill into the dataset's
`language_persistent` column (`lerobot_casil.alignment.subtasks`: LeRobot 0.6's schema, all-or-nothing), so
LeRobot's own tools read them and CasIL can train on them with `--policy.aligner=annotations`.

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
import sys
from pathlib import Path

from lerobot_casil.alignment import (
    ALIGNER_TYPES,
    DEFAULT_ALIGNER,
    DEFAULT_CLIP_MODEL,
    DEFAULT_NEIGHBOURS,
    align_dataset,
    load_episode_arrays,
)
from lerobot_casil.alignment.report import write_report
from lerobot_casil.alignment.scoring import PHASES_FILENAME, expert_phase_alignment, read_expert_phases
from lerobot_casil.alignment.subtasks import subtask_rows, write_subtask_annotations
from lerobot_casil.priors import DATASET_PRIORS_DIRNAME, load_task_priors
from lerobot_casil.text import HASHING_ENCODER, MINILM_ID


def annotate(
    root: str | Path,
    priors: str | Path | None = None,
    aligner: str = DEFAULT_ALIGNER,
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
    if not (root / "meta" / "info.json").is_file():
        raise FileNotFoundError(
            f"{root} is not a LeRobotDataset folder (no meta/info.json). Give --root the dataset's local folder, "
            "the one holding meta/ and data/ (for a Hub dataset: its folder in the LeRobot cache)."
        )
    meta = LeRobotDatasetMetadata(repo_id, root=root)
    tasks = {int(r.task_index): t for t, r in meta.tasks.iterrows()}
    task_priors = load_task_priors(priors or root / DATASET_PRIORS_DIRNAME, list(tasks.values()))
    episodes = load_episode_arrays(root, meta.features)
    phases = read_expert_phases(root)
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
    p.add_argument("--aligner", default=DEFAULT_ALIGNER, choices=[a for a in ALIGNER_TYPES if a != "annotations"])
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
    except (FileNotFoundError, ValueError) as e:  # PriorFileError and AlignmentError are ValueErrors
        sys.exit(f"casil-annotate: error: {e}\ncasil-annotate: the dataset was left as it was.")


if __name__ == "__main__":
    main()
