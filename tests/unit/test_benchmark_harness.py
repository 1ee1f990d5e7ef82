"""The benchmark harness's small pieces: evaluation options, cell names and lerobot-train's rate lines."""

from types import SimpleNamespace

from lerobot_casil.bench.benchmark import cell_name
from lerobot_casil.bench.runs import EVAL_PERTURBATION, eval_env_args, training_rates


def test_eval_env_args_match_the_recorded_observations():
    assert eval_env_args() == []
    assert eval_env_args(64) == ["--env.obs_type=pixels_robot_state", "--env.image_size=64"]
    perturbed = eval_env_args(None, perturbed=True)
    assert perturbed == [f"--env.{k}={v}" for k, v in EVAL_PERTURBATION.items()] and len(perturbed) == 2


def test_cell_names_keep_old_cells_and_separate_new_settings():
    base = dict(steps=1500, eval_episodes=50, observations="state", image_size=64, perturb=False, curve_every=0)
    assert cell_name("bc", "fetch", 50, 1000, SimpleNamespace(**base)) == "bc__fetch__50demos__seed1000__1500steps__50eval"
    names = {cell_name("bc", "fetch", 50, 1000, SimpleNamespace(**{**base, **change}))
             for change in ({}, {"perturb": True}, {"observations": "camera"}, {"observations": "camera", "image_size": 96},
                            {"observations": "camera", "perturb": True}, {"curve_every": 500})}
    assert len(names) == 6


def test_training_rates_skip_the_first_window_and_take_medians():
    lines = [
        "INFO step:100 smpl:3K loss:0.5 updt_s:0.900 data_s:0.100 smp/s:32",  # start-up and compilation
        "INFO step:200 smpl:6K loss:0.4 updt_s:0.060 data_s:0.020 smp/s:400",
        "INFO step:300 smpl:9K loss:0.3 updt_s:0.050 data_s:0.010 smp/s:533",
        "INFO step:400 smpl:12K loss:0.3 updt_s:0.070 data_s:0.030 smp/s:320",
    ]
    rates = training_rates("\n".join(lines))
    assert rates["samples_per_s"] == 400
    assert abs(rates["data_share"] - 0.02 / 0.08) < 1e-9
    assert training_rates(lines[0]) == {}


def test_every_method_config_builds_its_policy_config():
    """Each benchmark method's `--config_path` exists and its policy fields build that policy type's config
    (a renamed field or a typo fails here, not an hour into a grid); bc_small is BC at CasIL's low-level size."""
    import json
    from pathlib import Path

    from lerobot.configs import PreTrainedConfig

    import lerobot_casil  # noqa: F401  (registers the policy types)
    from lerobot_casil.bench.benchmark import METHODS

    repo = Path(__file__).resolve().parents[2]
    built = {}
    for method, (_, train_args) in METHODS.items():
        (path,) = [a.split("=", 1)[1] for a in train_args if a.startswith("--config_path=")]
        fields = dict(json.loads((repo / path).read_text())["policy"])
        built[method] = PreTrainedConfig.get_choice_class(fields.pop("type"))(**fields)
    casil = built["casil"]
    assert (built["bc_small"].n_layers, built["bc_small"].dim_feedforward) == (casil.n_layers, casil.dim_feedforward)
    assert built["bc"].n_layers > casil.n_layers
