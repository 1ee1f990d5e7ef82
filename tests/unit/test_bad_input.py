"""The bad-input table (docs/BAD_INPUT.md): every case gives its documented error (or documented behaviour),
with a message that names what is wrong, and leaves nothing half-written.

Each case is a function `case(ctx) -> callable`; calling the callable must raise `error` with a message
matching `match`. `ctx` gives the session's Fetch dataset, a scratch folder and helpers.
"""

import json
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import torch
from support.policies import make_any, make_casil

from lerobot_casil.alignment import AlignmentError
from lerobot_casil.camera_frames import CameraFramesError
from lerobot_casil.policies.common.loading import CheckpointError
from lerobot_casil.priors import PriorFileError, load_task_priors, slugify

TASK = "Pick up the block and place it at the target."
DOCS = Path(__file__).resolve().parents[2] / "docs" / "BAD_INPUT.md"


@dataclass
class Ctx:
    dataset: Path
    tmp: Path

    def copy(self) -> Path:
        """A private copy of the Fetch dataset to break."""
        root = self.tmp / "copy"
        shutil.copytree(self.dataset, root)
        return root

    def priors(self, text: str, name: str | None = None, encoding="utf-8") -> Path:
        folder = self.tmp / "priors"
        folder.mkdir(exist_ok=True)
        path = folder / (name or f"{slugify(TASK)}.txt")
        path.write_bytes(text.encode(encoding) if isinstance(text, str) else text)
        return folder


def edit_column(root: Path, column: str, fn) -> None:
    """Rewrite one column of the dataset's data files in place (fn: numpy array -> numpy array)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    for f in sorted((root / "data").rglob("*.parquet")):
        table = pq.read_table(f)
        values = fn(np.asarray(table[column].to_pylist()))
        col = pa.array(list(values)) if values.ndim == 1 else pa.array([list(v) for v in values])
        pq.write_table(table.set_column(table.schema.get_field_index(column), column, col), f)


def saved_checkpoint(ctx: Ctx, policy_type="casil") -> Path:
    policy, _ = make_any(policy_type, ctx.dataset, **({"text_encoder": "hashing"} if policy_type == "casil" else {}))
    path = ctx.tmp / f"{policy_type}_ckpt"
    policy.save_pretrained(path)
    return path


def casil_class():
    from lerobot_casil.policies.casil.modeling_casil import CasILPolicy

    return CasILPolicy


# ---------------------------------------------------------------- prior files
def prior_file_missing(ctx):
    return lambda: load_task_priors(ctx.tmp / "nope.txt", [TASK])


def prior_folder_without_the_tasks_file(ctx):
    folder = ctx.priors("A.\n", name="other_task.txt")
    return lambda: load_task_priors(folder, [TASK])


def prior_file_empty(ctx):
    folder = ctx.priors("")
    return lambda: load_task_priors(folder, [TASK])


def prior_file_only_comments(ctx):
    folder = ctx.priors("# just\n# comments\n\n")
    return lambda: load_task_priors(folder, [TASK])


def prior_file_duplicate_lines(ctx):
    folder = ctx.priors("Grasp.\nMove.\nGrasp.\n")
    return lambda: load_task_priors(folder, [TASK])


def prior_file_not_utf8(ctx):
    folder = ctx.priors(b"Grasp the \xff\xfe mug.\n")
    return lambda: load_task_priors(folder, [TASK])


def prior_file_two_task_headers(ctx):
    folder = ctx.priors("# task: a\n# task: b\nGrasp.\n")
    return lambda: load_task_priors(folder, [TASK])


def dataset_task_without_prior_file(ctx):
    root = ctx.copy()
    for f in (root / "cognition_priors").iterdir():
        f.unlink()
    return lambda: make_casil(root)


def priors_path_does_not_exist(ctx):
    return lambda: make_casil(ctx.dataset, priors_path=str(ctx.tmp / "missing_priors"))


# ---------------------------------------------------------------- datasets
def episode_shorter_than_its_skills(ctx):
    skills = "".join(f"Skill {i}.\n" for i in range(40))  # fetch episodes are ~29 frames
    folder = ctx.priors(skills)
    return lambda: make_casil(ctx.dataset, priors_path=str(folder))


def nan_in_states(ctx):
    root = ctx.copy()
    edit_column(root, "observation.state", lambda a: np.where(np.arange(len(a))[:, None] == 3, np.nan, a))
    return lambda: make_casil(root, use_alignment_cache=False)


def inf_in_actions(ctx):
    root = ctx.copy()
    edit_column(root, "action", lambda a: np.where(np.arange(len(a))[:, None] == 5, np.inf, a))
    return lambda: make_casil(root, use_alignment_cache=False)


def zero_length_dataset(ctx):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = ctx.tmp / "empty"
    features = {"observation.state": {"dtype": "float32", "shape": (4,), "names": None},
                "action": {"dtype": "float32", "shape": (2,), "names": None}}
    LeRobotDataset.create(repo_id="local/empty", fps=10, features=features, root=root, use_videos=False).finalize()
    return lambda: make_casil(root)


def no_observation_features(ctx):
    from lerobot.configs.types import FeatureType, PolicyFeature

    from lerobot_casil.policies.casil.configuration_casil import CasILConfig

    cfg = CasILConfig(input_features={}, output_features={"action": PolicyFeature(FeatureType.ACTION, (4,))})
    return lambda: casil_class()(cfg)


def no_action_feature(ctx):
    from lerobot.configs.types import FeatureType, PolicyFeature

    from lerobot_casil.policies.casil.configuration_casil import CasILConfig

    cfg = CasILConfig(input_features={"observation.state": PolicyFeature(FeatureType.STATE, (4,))}, output_features={})
    return lambda: casil_class()(cfg)


def new_policy_from_prior_files_without_headers(ctx):
    from lerobot.configs.types import FeatureType, PolicyFeature

    from lerobot_casil.policies.casil.configuration_casil import CasILConfig

    folder = ctx.priors("Reach.\nGrasp.\n", name="my_task.txt")  # no '# task:' header, and no dataset
    cfg = CasILConfig(input_features={"observation.state": PolicyFeature(FeatureType.STATE, (4,))},
                      output_features={"action": PolicyFeature(FeatureType.ACTION, (4,))},
                      priors_path=str(folder), text_encoder="hashing")
    return lambda: casil_class()(cfg)


def non_numeric_state_column(ctx):
    from lerobot_casil.alignment import load_episode_arrays

    root = ctx.copy()
    edit_column(root, "observation.state", lambda a: np.array(["x"] * len(a)))
    return lambda: load_episode_arrays(root, {"observation.state": {}, "action": {}})


def dataset_changed_after_alignment(ctx):
    policy, meta = make_casil(ctx.dataset)
    bad = {"index": torch.tensor([meta.total_frames + 5]), "action": torch.zeros(1, 8, 4)}
    return lambda: policy.forward(bad)


# ---------------------------------------------------------------- config values
def config_bad(**fields):
    def case(ctx):
        from lerobot_casil.policies.casil.configuration_casil import CasILConfig

        return lambda: CasILConfig(**fields)

    return case


def skill_order_unknown_skill(ctx):
    from lerobot_casil.policies.casil.configuration_casil import CasILConfig

    return lambda: CasILConfig(task_priors={TASK: ["A.", "B."]}, skill_order=["C."])


# ---------------------------------------------------------------- run time
def _stepped_policy(ctx, **overrides):
    from support.policies import rollout

    policy, meta = make_casil(ctx.dataset, **overrides)
    rollout(policy, meta.stats, steps=1)
    return policy, meta


def set_skill_unknown_text(ctx):
    policy, _ = _stepped_policy(ctx)
    return lambda: policy.set_skill("Dance.")


def set_skill_index_out_of_range(ctx):
    policy, _ = _stepped_policy(ctx)
    return lambda: policy.set_skill(9)


def observation_of_another_env(ctx):
    policy, _ = make_casil(ctx.dataset)
    obs = {"observation.state": torch.zeros(1, 18), "observation.environment_state": torch.zeros(1, 21),
           "task": [TASK]}
    return lambda: policy.select_action(obs)


def image_of_another_size(ctx):
    from lerobot.configs.types import FeatureType, PolicyFeature

    from lerobot_casil.policies.casil.configuration_casil import CasILConfig
    from lerobot_casil.policies.common.encoders import ObservationEncoder

    cfg = CasILConfig(input_features={"observation.image": PolicyFeature(FeatureType.VISUAL, (3, 96, 96))},
                      output_features={"action": PolicyFeature(FeatureType.ACTION, (4,))})
    enc = ObservationEncoder(cfg)
    return lambda: enc({"observation.image": torch.zeros(1, 3, 64, 64)}, (1,))


def missing_input_at_run_time(ctx):
    policy, _ = make_casil(ctx.dataset)
    key = next(iter(policy.obs_encoder.expected_shapes))
    return lambda: policy.select_action({"task": [TASK], "observation.other": torch.zeros(1, 3)} | {
        k: torch.zeros(1, *s) for k, s in policy.obs_encoder.expected_shapes.items() if k != key})


def unknown_task_in_multi_task_policy(ctx):
    policy, _ = make_casil(ctx.dataset)
    policy._task_ids.tasks = [TASK, "Another task."]
    return lambda: policy._task_ids({"task": ["Unknown."]}, 1, "cpu")


# ---------------------------------------------------------------- checkpoints
def truncated_safetensors(ctx):
    path = saved_checkpoint(ctx)
    data = (path / "model.safetensors").read_bytes()
    (path / "model.safetensors").write_bytes(data[: len(data) // 3])
    return lambda: casil_class().from_pretrained(path)


def checkpoint_of_another_policy_type(ctx):
    path = saved_checkpoint(ctx, "bc")
    return lambda: casil_class().from_pretrained(path)


def checkpoint_without_weights(ctx):
    path = saved_checkpoint(ctx)
    (path / "model.safetensors").unlink()
    return lambda: casil_class().from_pretrained(path)


def checkpoint_config_without_priors(ctx):
    path = saved_checkpoint(ctx)
    cfg = json.loads((path / "config.json").read_text())
    cfg["task_priors"], cfg["text_feature_dim"] = {}, 0
    (path / "config.json").write_text(json.dumps(cfg))
    return lambda: casil_class().from_pretrained(path)


def checkpoint_from_another_plugin_version(ctx):
    path = saved_checkpoint(ctx)
    cfg = json.loads((path / "config.json").read_text())
    cfg["skill_switch_margin"] = 0.5  # a field this version does not have
    (path / "config.json").write_text(json.dumps(cfg))
    return lambda: casil_class().from_pretrained(path)


def checkpoint_config_not_json(ctx):
    path = saved_checkpoint(ctx)
    text = (path / "config.json").read_text()
    (path / "config.json").write_text(text[: len(text) // 2])
    return lambda: casil_class().from_pretrained(path)


# ---------------------------------------------------------------- aligners
def _align(ctx, root=None, **kwargs):
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    from lerobot_casil.alignment import align_dataset

    root = root or ctx.dataset
    meta = LeRobotDatasetMetadata("local/x", root=root)
    tasks = {int(r.task_index): t for t, r in meta.tasks.iterrows()}
    priors = load_task_priors(root / "cognition_priors", list(tasks.values()))
    return lambda: align_dataset(root, meta.features, tasks, priors, use_cache=False, **kwargs)


def clip_aligner_without_images(ctx):
    return _align(ctx, aligner="clip")


def annotations_aligner_without_subtask_rows(ctx):
    return _align(ctx, aligner="annotations")


def align_unknown_episodes(ctx):
    return _align(ctx, episodes=[0, 999])


# ---------------------------------------------------------------- commands
def collect_into_non_empty_folder(ctx):
    from lerobot_casil.bench.collect import collect

    (ctx.tmp / "full").mkdir()
    (ctx.tmp / "full" / "keep.txt").write_text("mine")
    return lambda: collect("fetch", 1, ctx.tmp / "full", "local/x", progress=False)


def collect_interrupted(ctx):
    import lerobot_casil.bench.collect as collect_module

    real = collect_module.rollout_expert
    calls = []

    def interrupted(*args, **kwargs):
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    def run():
        collect_module.rollout_expert = interrupted
        try:
            collect_module.collect("fetch", 5, ctx.tmp / "interrupted", "local/x", progress=False)
        finally:
            collect_module.rollout_expert = real

    return run


def collect_unknown_env(ctx):
    from lerobot_casil.bench.collect import collect

    return lambda: collect("humanoid", 1, ctx.tmp / "h", "local/x", progress=False)


def annotate_unknown_aligner(ctx):
    from lerobot_casil.cli.annotate import main

    return lambda: main(["--dataset.root", str(ctx.dataset), "--aligner", "magic"])


def annotate_a_folder_that_is_not_a_dataset(ctx):
    from lerobot_casil.cli.annotate import main

    (ctx.tmp / "videos").mkdir()
    return lambda: main(["--root", str(ctx.tmp / "videos"), "--report-dir", str(ctx.tmp / "report")])


def annotate_without_prior_files(ctx):
    from lerobot_casil.cli.annotate import main

    root = ctx.copy()
    shutil.rmtree(root / "cognition_priors")
    return lambda: main(["--root", str(root), "--report-dir", str(ctx.tmp / "report")])


def collect_root_is_a_file(ctx):
    from lerobot_casil.bench.collect import collect

    (ctx.tmp / "demos.parquet").write_text("not a folder")
    return lambda: collect("fetch", 1, ctx.tmp / "demos.parquet", "local/x", progress=False)


def collect_zero_episodes(ctx):
    from lerobot_casil.bench.collect import collect

    return lambda: collect("fetch", 0, ctx.tmp / "none", "local/x", progress=False)


def collect_kitchen_order_with_a_repeat(ctx):
    from lerobot_casil.bench.collect import collect

    return lambda: collect("kitchen", 1, ctx.tmp / "k", "local/x", orders=[[0, 0, 1, 2]], progress=False)


def collect_orders_for_an_env_without_orders(ctx):
    from lerobot_casil.bench.collect import collect

    return lambda: collect("fetch", 1, ctx.tmp / "f", "local/x", orders=[[1, 0, 2, 3]], progress=False)


def card_on_a_folder_without_checkpoint(ctx):
    from lerobot_casil.cli.card import main

    return lambda: main([str(ctx.tmp)])


def rollout_of_another_policy_type(ctx):
    from lerobot_casil.cli.rollout import main

    path = saved_checkpoint(ctx, "bc")
    return lambda: main(["--policy.path", str(path), "--env", "fetch", "--out", str(ctx.tmp / "r")])


def kitchen_env_order_with_a_repeat(ctx):
    from lerobot_casil.bench.envs.configs import CasILKitchenEnv

    return lambda: CasILKitchenEnv(order="0113")


def add_task_with_another_prior(ctx):
    policy, _ = make_casil(ctx.dataset)
    return lambda: policy.add_tasks({TASK: ["Move the gripper above the block."]})


def extra_priors_path_without_task_headers(ctx):
    from lerobot_casil.policies.casil.configuration_casil import CasILConfig
    from lerobot_casil.policies.casil.modeling_casil import CasILPolicy

    path = saved_checkpoint(ctx, "casil")
    folder = ctx.tmp / "extra"
    folder.mkdir()
    (folder / "new.txt").write_text("Reach.\nGrasp.\n")
    config = CasILConfig.from_pretrained(path)
    config.extra_priors_path = str(folder)
    return lambda: CasILPolicy.from_pretrained(path, config=config)


def collect_videos_without_images(ctx):
    from lerobot_casil.bench.collect import collect

    return lambda: collect("fetch", 1, ctx.tmp / "v", "local/x", videos=True, progress=False)


def video_file_missing(ctx):
    from lerobot_casil.bench.collect import collect

    root = ctx.tmp / "video"
    collect("fetch", 2, root, "local/casil_fetch", images=True, videos=True, image_size=32, robot_state_only=True,
            progress=False)
    for video in root.rglob("*.mp4"):
        video.unlink()
    return lambda: make_casil(root)


CASES = {
    # name: (case, error, message regex)
    "prior_file_missing": (prior_file_missing, PriorFileError, "not found"),
    "prior_folder_without_the_tasks_file": (prior_folder_without_the_tasks_file, PriorFileError, slugify(TASK)),
    "prior_file_empty": (prior_file_empty, PriorFileError, "has no skills"),
    "prior_file_only_comments": (prior_file_only_comments, PriorFileError, "has no skills"),
    "prior_file_duplicate_lines": (prior_file_duplicate_lines, PriorFileError, "listed twice"),
    "prior_file_not_utf8": (prior_file_not_utf8, PriorFileError, "not valid UTF-8"),
    "prior_file_two_task_headers": (prior_file_two_task_headers, PriorFileError, "second '# task:'"),
    "dataset_task_without_prior_file": (dataset_task_without_prior_file, PriorFileError, "cognition_priors"),
    "priors_path_does_not_exist": (priors_path_does_not_exist, PriorFileError, "missing_priors"),
    "episode_shorter_than_its_skills": (episode_shorter_than_its_skills, AlignmentError, "fewer than the 40 skills"),
    "nan_in_states": (nan_in_states, AlignmentError, "Episode 0 .* NaN or inf"),
    "inf_in_actions": (inf_in_actions, AlignmentError, "NaN or inf"),
    "zero_length_dataset": (zero_length_dataset, ValueError, "no (tasks|frames)"),
    "non_numeric_state_column": (non_numeric_state_column, AlignmentError, "'observation.state' .* not numeric"),
    "no_observation_features": (no_observation_features, ValueError, "needs at least one of observation.state"),
    "no_action_feature": (no_action_feature, ValueError, "needs an 'action' output feature"),
    "new_policy_from_prior_files_without_headers": (new_policy_from_prior_files_without_headers, PriorFileError,
                                                    "my_task.txt has no '# task: <task string>' header"),
    "dataset_changed_after_alignment": (dataset_changed_after_alignment, RuntimeError, "missing from the alignment"),
    "config_unknown_aligner": (config_bad(aligner="magic"), ValueError, "aligner must be one of"),
    "config_history_length_zero": (config_bad(history_length=0), ValueError, "history_length must be >= 1"),
    "config_negative_cognition_weight": (config_bad(cognition_weight=-1.0), ValueError, "cognition_weight"),
    "config_chain_dropout_one": (config_bad(chain_dropout=1.0), ValueError, "chain_dropout must be in"),
    "config_negative_termination_overshoot": (config_bad(termination_overshoot=-1), ValueError,
                                              "termination_overshoot must be >= 0"),
    "config_unknown_termination_input": (config_bad(termination_input="clock"), ValueError,
                                         "termination_input must be one of"),
    "config_unknown_action_input": (config_bad(action_input="window"), ValueError, "action_input must be one of"),
    "config_unknown_step_positions": (config_bad(step_positions="episode"), ValueError,
                                      "step_positions must be one of"),
    "config_heads_do_not_divide_width": (config_bad(dim_model=130), ValueError, "divisible by n_heads"),
    "config_unknown_action_loss": (config_bad(action_loss="huber"), ValueError, "action_loss must be"),
    "config_no_mixture_component": (config_bad(action_loss="gmm", action_mixtures=0), ValueError,
                                    "action_mixtures must be >= 1"),
    "config_unknown_vision_backbone": (config_bad(vision_backbone="vit"), ValueError, "vision_backbone must be"),
    "config_ema_decay_of_one": (config_bad(ema_decay=1.0), ValueError, r"ema_decay must be in \[0, 1\)"),
    "config_empty_skill_list": (config_bad(task_priors={TASK: []}), ValueError, "is empty"),
    "skill_order_unknown_skill": (skill_order_unknown_skill, ValueError, "skill_order entry 'C.'.*Known skills"),
    "set_skill_unknown_text": (set_skill_unknown_text, ValueError, "Unknown skill 'Dance.'.*Known skills"),
    "set_skill_index_out_of_range": (set_skill_index_out_of_range, ValueError, "out of range"),
    "observation_of_another_env": (observation_of_another_env, ValueError, "'observation.state' has per-step shape"),
    "image_of_another_size": (image_of_another_size, ValueError, r"\(3, 64, 64\), but this policy was trained on"),
    "missing_input_at_run_time": (missing_input_at_run_time, ValueError, "Missing input"),
    "unknown_task_in_multi_task_policy": (unknown_task_in_multi_task_policy, ValueError, "Unknown task 'Unknown.'"),
    "truncated_safetensors": (truncated_safetensors, CheckpointError, "weights of the checkpoint .* are damaged"),
    "checkpoint_of_another_policy_type": (checkpoint_of_another_policy_type, CheckpointError, "holds a 'bc' checkpoint"),
    "checkpoint_without_weights": (checkpoint_without_weights, FileNotFoundError, "model.safetensors"),
    "checkpoint_config_without_priors": (checkpoint_config_without_priors, CheckpointError,
                                         "has no task_priors: the checkpoint is incomplete"),
    "checkpoint_from_another_plugin_version": (checkpoint_from_another_plugin_version, CheckpointError,
                                               r"does not know: \['skill_switch_margin'\].*another version"),
    "checkpoint_config_not_json": (checkpoint_config_not_json, CheckpointError, "is not valid JSON"),
    "clip_aligner_without_images": (clip_aligner_without_images, AlignmentError, "needs camera images"),
    "annotations_aligner_without_subtask_rows": (annotations_aligner_without_subtask_rows, AlignmentError,
                                                 "has no .language_persistent. column.*Write subtask rows first"),
    "align_unknown_episodes": (align_unknown_episodes, AlignmentError, r"Episodes \[999\] are not in the dataset"),
    "collect_into_non_empty_folder": (collect_into_non_empty_folder, FileExistsError, "not empty"),
    "collect_root_is_a_file": (collect_root_is_a_file, FileExistsError, "already exists"),
    "collect_zero_episodes": (collect_zero_episodes, ValueError, "at least 1"),
    "collect_kitchen_order_with_a_repeat": (collect_kitchen_order_with_a_repeat, ValueError,
                                            "lists each of the subtasks 0..3 once"),
    "collect_orders_for_an_env_without_orders": (collect_orders_for_an_env_without_orders, ValueError,
                                                 "only for envs whose subtasks can be done in any order"),
    "annotate_a_folder_that_is_not_a_dataset": (annotate_a_folder_that_is_not_a_dataset, SystemExit,
                                                "not a LeRobotDataset folder .no meta/info.json"),
    "annotate_without_prior_files": (annotate_without_prior_files, SystemExit,
                                     "(?s)casil-annotate: error: .*cognition_priors.*left as it was"),
    "collect_interrupted": (collect_interrupted, KeyboardInterrupt, ""),
    "collect_unknown_env": (collect_unknown_env, ValueError, "Unknown env 'humanoid'"),
    "annotate_unknown_aligner": (annotate_unknown_aligner, SystemExit, ""),
    "card_on_a_folder_without_checkpoint": (card_on_a_folder_without_checkpoint, SystemExit, "has no config.json"),
    "rollout_of_another_policy_type": (rollout_of_another_policy_type, SystemExit, "holds a 'bc' policy"),
    "kitchen_env_order_with_a_repeat": (kitchen_env_order_with_a_repeat, ValueError, "each subtask digit 0-3 once"),
    "add_task_with_another_prior": (add_task_with_another_prior, PriorFileError, "already known to this policy"),
    "extra_priors_path_without_task_headers": (extra_priors_path_without_task_headers, PriorFileError,
                                               "new.txt has no '# task: <task string>' header"),
    "collect_videos_without_images": (collect_videos_without_images, ValueError, "needs images=True"),
    "video_file_missing": (video_file_missing, CameraFramesError,
                           r"camera 'observation.image' of episode 0 from .*\.mp4.*missing or damaged"),
}


def _snapshot(folder: Path) -> dict:
    return {str(p.relative_to(folder)): p.stat().st_size for p in folder.rglob("*") if p.is_file()}


@pytest.mark.parametrize("name", list(CASES))
def test_bad_input(name, fetch_dataset, tmp_path):
    case, error, match = CASES[name]
    before = _snapshot(fetch_dataset)
    call = case(Ctx(fetch_dataset, tmp_path))
    scratch_before = set(_snapshot(tmp_path))
    with pytest.raises(error, match=match) as err:
        call()
    if error is Exception:
        assert not isinstance(err.value, AssertionError)
    assert _snapshot(fetch_dataset) == before  # the shared dataset is never touched
    new_files = set(_snapshot(tmp_path)) - scratch_before
    assert not new_files, f"{name} left files behind: {sorted(new_files)[:5]}"
    assert not list(tmp_path.glob(".*partial*"))


def test_every_case_is_documented():
    text = DOCS.read_text()
    missing = [name for name in CASES if f"`{name}`" not in text]
    assert not missing, f"add these cases to {DOCS}: {missing}"
    assert len(CASES) >= 30
