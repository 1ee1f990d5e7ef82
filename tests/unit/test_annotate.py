"""The 'clip' and 'annotations' aligners, and `casil-annotate` (writing LeRobot subtask rows, atomically)."""

import hashlib
import json
import shutil

import numpy as np
import pytest
import torch
from support.tiny_clip import TEXTS, build_tiny_clip, colour_frames

from lerobot_casil.alignment import AlignmentError, align_dataset
from lerobot_casil.alignment.annotations import map_texts_to_priors
from lerobot_casil.alignment.subtasks import read_subtask_rows
from lerobot_casil.alignment.vision_language import VisionLanguageScorer

COLOUR_TASK = "Paint the square red, green, blue and yellow."


def _meta(root):
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    meta = LeRobotDatasetMetadata("local/test", root=root)
    return meta, {int(r.task_index): t for t, r in meta.tasks.iterrows()}


def _tree_digest(root):
    h = hashlib.sha256()
    for p in sorted(root.rglob("*")):
        if p.is_file():
            h.update(str(p.relative_to(root)).encode())
            h.update(p.read_bytes())
    return h.hexdigest()


@pytest.fixture(scope="module")
def tiny_clip(tmp_path_factory):
    return build_tiny_clip(tmp_path_factory.mktemp("tiny_clip"))


def _write_colour_dataset(root, videos: bool):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    features = {
        "observation.image": {"dtype": "video" if videos else "image", "shape": (32, 32, 3),
                              "names": ["height", "width", "channel"]},
        "observation.state": {"dtype": "float32", "shape": (2,), "names": None},
        "action": {"dtype": "float32", "shape": (2,), "names": None},
    }
    ds = LeRobotDataset.create("local/colour", fps=10, features=features, root=root, use_videos=videos)
    lengths = [[6, 9, 5, 8], [10, 4, 7, 6]]
    rng = np.random.default_rng(0)
    for ep, seg in enumerate(lengths):
        labels = np.repeat(np.arange(4), seg)
        for frame in colour_frames(labels, seed=ep):
            ds.add_frame(
                {
                    "observation.image": frame,
                    "observation.state": rng.normal(size=2).astype(np.float32),
                    "action": rng.normal(size=2).astype(np.float32),
                    "task": COLOUR_TASK,
                }
            )
        ds.save_episode()
    ds.finalize()
    return root, [list(np.cumsum([0, *seg[:-1]])) for seg in lengths]


@pytest.fixture(scope="module")
def colour_dataset(tmp_path_factory):
    """Two image episodes whose frames are solid colours, one colour per skill, with known boundaries."""
    return _write_colour_dataset(tmp_path_factory.mktemp("colour") / "ds", videos=False)


@pytest.fixture(scope="module")
def colour_video_dataset(tmp_path_factory):
    """The same episodes with the camera stored as an MP4 video feature (as lerobot-record writes it)."""
    return _write_colour_dataset(tmp_path_factory.mktemp("colour_video") / "ds", videos=True)


def _clip_align(root, texts, model, **kwargs):
    meta, tasks = _meta(root)
    return align_dataset(root, meta.features, tasks, {COLOUR_TASK: texts}, aligner="clip",
                         alignment_model=str(model), use_cache=False, **kwargs)


def test_clip_aligner_finds_the_coloured_skills(tiny_clip, colour_dataset):
    root, true_starts = colour_dataset
    result = _clip_align(root, TEXTS, tiny_clip, return_scores=True)
    assert [result.starts[ep] for ep in sorted(result.starts)] == true_starts
    assert result.scores[0].shape == (28, 4)
    # The texts decide: listing them in another order moves the boundaries.
    other = _clip_align(root, [TEXTS[1], TEXTS[0], TEXTS[2], TEXTS[3]], tiny_clip)
    assert other.starts != result.starts


def test_clip_aligner_reads_a_video_camera(tiny_clip, colour_video_dataset, colour_dataset):
    """A video feature is decoded once per episode through LeRobot's video decoder: the frames are exactly what
    LeRobotDataset[i] returns, close to the recorded ones (the codec is lossy), and the clip aligner finds the
    same skills as on the PNG frames."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_casil.camera_frames import episode_frames

    root, true_starts = colour_video_dataset
    meta, _ = _meta(root)
    assert meta.features["observation.image"]["dtype"] == "video" and list(root.rglob("*.mp4"))
    dataset = LeRobotDataset("local/test", root=root)
    png, _ = _meta(colour_dataset[0])
    recorded = {ep: frames for ep, _, frames in episode_frames(png, "observation.image")}
    for ep, index, frames in episode_frames(meta, "observation.image"):
        assert frames.dtype == torch.uint8 and frames.shape == (len(index), 3, 32, 32)
        for row, i in enumerate(index):
            assert torch.equal(frames[row], (dataset[int(i)]["observation.image"] * 255).round().to(torch.uint8))
        assert (frames.float() - recorded[ep].float()).abs().mean() < 20
    result = _clip_align(root, TEXTS, tiny_clip)
    assert [result.starts[ep] for ep in sorted(result.starts)] == true_starts


def test_clip_aligner_errors(tiny_clip, colour_dataset, fetch_dataset, tmp_path):
    root, _ = colour_dataset
    with pytest.raises(AlignmentError, match="not an image feature"):
        _clip_align(root, TEXTS, tiny_clip, camera="observation.images.top")
    meta, tasks = _meta(fetch_dataset)
    with pytest.raises(AlignmentError, match="needs camera images"):
        align_dataset(fetch_dataset, meta.features, tasks, {tasks[0]: TEXTS}, aligner="clip", use_cache=False)
    with pytest.raises(OSError, match="alignment_model"):
        VisionLanguageScorer(str(tmp_path / "no_such_model"))


def test_annotate_writes_lerobot_subtask_rows_that_the_annotations_aligner_reads(fetch_dataset, tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_casil.cli.annotate import annotate
    from lerobot_casil.bench.envs.fetch import FETCH_PRIORS

    root = tmp_path / "ds"
    shutil.copytree(fetch_dataset, root)
    stats = annotate(root, aligner="controller_em", text_encoder="hashing", report_dir=tmp_path / "report")
    for name in ("timelines.png", "scores.png", "boundaries.json", "boundaries.md"):
        assert (tmp_path / "report" / name).stat().st_size > 0
    (task_stats,) = stats.values()
    assert task_stats["episodes"] == 12 and task_stats["frame_accuracy"] > 0.9

    # LeRobot reads the rows: every frame carries the episode's four subtask rows, in the prior order.
    ds = LeRobotDataset("local/test", root=root)
    item = ds[5]
    rows = [r for r in item["language_persistent"] if r["style"] == "subtask"]
    assert [r["content"] for r in rows] == FETCH_PRIORS and rows[0]["timestamp"] == 0.0

    meta, tasks = _meta(root)
    priors = {tasks[0]: FETCH_PRIORS}
    em = align_dataset(root, meta.features, tasks, priors, aligner="controller_em", use_cache=False)
    from_rows = align_dataset(root, meta.features, tasks, priors, aligner="annotations", use_cache=False)
    assert from_rows.starts == em.starts

    # Annotating again replaces the subtask rows instead of adding more.
    annotate(root, aligner="uniform", text_encoder="hashing", report_dir=tmp_path / "report2")
    rows = read_subtask_rows(root, _meta(root)[0].features)
    assert all(len(r) == 4 for r in rows.values())
    uniform = align_dataset(root, meta.features, tasks, priors, aligner="uniform", use_cache=False)
    assert (
        align_dataset(root, meta.features, tasks, priors, aligner="annotations", use_cache=False).starts
        == uniform.starts
    )


def test_annotate_failure_leaves_the_dataset_untouched(fetch_dataset, tmp_path, monkeypatch):
    import lerobot_casil.alignment.subtasks as subtasks
    import lerobot_casil.cli.annotate as annotate_mod

    root = tmp_path / "ds"
    shutil.copytree(fetch_dataset, root)
    before = _tree_digest(root)

    def fail(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(subtasks, "_rewrite_shard", fail)
    with pytest.raises(SystemExit, match="left as it was"):
        annotate_mod.main(["--root", str(root), "--text-encoder", "hashing", "--report-dir", str(tmp_path / "r")])
    assert _tree_digest(root) == before
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".ds.annotate")]


def test_annotate_passes_neighbours_to_the_aligner_and_rejects_negative(fetch_dataset, tmp_path, monkeypatch):
    import lerobot_casil.cli.annotate as annotate_mod

    seen = {}

    def stop(*args, **kwargs):
        seen.update(kwargs)
        raise KeyboardInterrupt  # nothing past the aligner is needed here

    monkeypatch.setattr(annotate_mod, "align_dataset", stop)
    with pytest.raises(SystemExit, match="left as it was"):
        annotate_mod.main(["--root", str(fetch_dataset), "--text-encoder", "hashing", "--neighbours", "0"])
    assert seen["neighbours"] == 0
    with pytest.raises(SystemExit) as err:
        annotate_mod.main(["--root", str(fetch_dataset), "--neighbours", "-1"])
    assert err.value.code == 2  # argparse's usage error, before anything is read


def test_annotations_aligner_maps_paraphrases_and_reports_missing_rows(fetch_dataset):
    priors = ["Open the microwave door.", "Move the kettle to the top burner.", "Flip the light switch."]
    from lerobot_casil.text import embed_texts

    embed = lambda texts: embed_texts(texts, "hashing").numpy()  # noqa: E731
    mapping = map_texts_to_priors(
        ["flip the LIGHT switch", "open the microwave", "kettle to the top burner"], priors, embed
    )
    assert mapping == {"flip the LIGHT switch": 2, "open the microwave": 0, "kettle to the top burner": 1}
    meta, tasks = _meta(fetch_dataset)
    with pytest.raises(AlignmentError, match="no 'language_persistent' column"):
        align_dataset(fetch_dataset, meta.features, tasks, {tasks[0]: priors}, aligner="annotations", use_cache=False)


def test_annotations_aligner_needs_rows_in_every_episode(fetch_dataset, tmp_path):
    from lerobot_casil.alignment.subtasks import write_subtask_annotations

    root = tmp_path / "ds"
    shutil.copytree(fetch_dataset, root)
    meta, tasks = _meta(root)
    row = {
        "role": "assistant",
        "content": "Move the gripper above the block.",
        "style": "subtask",
        "timestamp": 0.0,
        "camera": None,
        "tool_calls": None,
    }
    write_subtask_annotations(root, {0: [row]})  # only episode 0 gets a row
    info = json.loads((root / "meta" / "info.json").read_text())
    assert info["features"]["language_persistent"]["dtype"] == "language"
    meta, tasks = _meta(root)
    with pytest.raises(AlignmentError, match="Episode 1 has no subtask rows"):
        align_dataset(
            root,
            meta.features,
            tasks,
            {tasks[0]: ["A.", "B."]},
            aligner="annotations",
            text_encoder="hashing",
            use_cache=False,
        )


def test_casil_trains_on_annotations(fetch_dataset, tmp_path):
    from support.policies import make_casil, train_steps

    from lerobot_casil.cli.annotate import annotate

    root = tmp_path / "ds"
    shutil.copytree(fetch_dataset, root)
    annotate(root, aligner="controller_em", text_encoder="hashing", report_dir=tmp_path / "report")
    policy, meta = make_casil(root, aligner="annotations")
    reference, _ = make_casil(root, aligner="controller_em")
    assert policy.alignment.starts == reference.alignment.starts
    history = train_steps(policy, meta, root, steps=3, batch_size=8)
    assert all(np.isfinite(h["loss"]) for h in history)


def test_annotate_from_expert_phases_writes_the_true_phases(fetch_dataset, tmp_path):
    from lerobot_casil.alignment.scoring import true_starts
    from lerobot_casil.cli.annotate import annotate
    from lerobot_casil.alignment.scoring import PHASES_FILENAME
    from lerobot_casil.bench.envs.fetch import FETCH_PRIORS

    root = tmp_path / "ds"
    shutil.copytree(fetch_dataset, root)
    phases = json.loads((root / PHASES_FILENAME).read_text())
    (task_stats,) = annotate(root, from_expert_phases=True, text_encoder="hashing", report_dir=tmp_path / "r").values()
    assert task_stats["frame_accuracy"] == 1.0 and task_stats["boundary_error_pct"] == 0.0
    meta, tasks = _meta(root)
    read = align_dataset(root, meta.features, tasks, {tasks[0]: FETCH_PRIORS}, aligner="annotations", use_cache=False)
    assert read.starts == {int(ep): list(true_starts(p, 4)) for ep, p in phases.items()}

    # Without the phase file (real demonstrations) it says so and writes nothing.
    (root / PHASES_FILENAME).unlink()
    before = _tree_digest(root)
    with pytest.raises(ValueError, match="needs a dataset made by casil-collect"):
        annotate(root, from_expert_phases=True, text_encoder="hashing", report_dir=tmp_path / "r2")
    assert _tree_digest(root) == before
