import json
from pathlib import Path

import numpy as np
import pytest

from lerobot_casil.alignment.scoring import PHASES_FILENAME
from lerobot_casil.bench.collect import ENVS, collect
from lerobot_casil.bench.envs.fetch import FETCH_PRIORS, FETCH_TASK
from lerobot_casil.bench.envs.kitchen import KITCHEN_PRIORS, KITCHEN_TASK
from lerobot_casil.bench.envs.maze import MAZE_PRIORS, MAZE_TASK
from lerobot_casil.priors import DATASET_PRIORS_DIRNAME, load_task_priors

REPO = Path(__file__).resolve().parents[2]
# env -> (state dim, environment-state dim, action dim, task, priors)
EXPECTED = {
    "fetch": (10, 18, 4, FETCH_TASK, FETCH_PRIORS),
    "kitchen": (18, 21, 9, KITCHEN_TASK, KITCHEN_PRIORS),
    "maze": (4, 8, 2, MAZE_TASK, MAZE_PRIORS),
}


@pytest.fixture(scope="module", params=sorted(EXPECTED))
def two_episodes(request, tmp_path_factory):
    env = request.param
    root = tmp_path_factory.mktemp("collect") / f"{env}2"
    summary = collect(env, 2, root, f"local/{env}2", seed=5, progress=False)
    return env, root, summary


def test_collected_dataset_loads_with_features_task_priors_and_phases(two_episodes):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    env, root, summary = two_episodes
    state_dim, env_dim, action_dim, task, priors = EXPECTED[env]
    ds = LeRobotDataset(f"local/{env}2", root=root)
    assert ds.num_episodes == 2
    shapes = [("observation.state", state_dim), ("observation.environment_state", env_dim), ("action", action_dim)]
    for key, dim in shapes:
        assert tuple(ds.meta.features[key]["shape"]) == (dim,)
    assert ds[0]["task"] == task
    assert load_task_priors(root / DATASET_PRIORS_DIRNAME, [task]) == {task: priors}
    phases = json.loads((root / PHASES_FILENAME).read_text())
    lengths = [int(x) for x in ds.meta.episodes["length"]]
    assert [len(phases[str(i)]) for i in range(2)] == lengths
    for i in range(2):
        p = np.array(phases[str(i)])
        # every skill, in order, each phase a contiguous run
        assert p[0] == 0 and np.all(np.diff(p) >= 0) and p[-1] == len(priors) - 1
        assert set(np.diff(p).tolist()) <= {0, 1}
    assert summary["rejection_rate"] < 0.5


@pytest.mark.parametrize("env", sorted(ENVS))
def test_the_repo_keeps_the_canonical_prior_file_of_every_env(env):
    task, priors = EXPECTED[env][3:]
    assert load_task_priors(REPO / "configs" / "priors", [task])[task] == priors


def test_same_arguments_give_the_same_data(two_episodes, tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    env, root, _ = two_episodes
    collect(env, 2, tmp_path / "again", f"local/{env}2", seed=5, progress=False)
    a = LeRobotDataset(f"local/{env}2", root=root)
    b = LeRobotDataset(f"local/{env}2", root=tmp_path / "again")
    assert len(a) == len(b)
    assert np.array_equal(
        np.stack([a[i]["action"].numpy() for i in range(len(a))]),
        np.stack([b[i]["action"].numpy() for i in range(len(b))]),
    )


def test_collect_refuses_a_non_empty_folder(tmp_path):
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "file").write_text("keep me")
    with pytest.raises(FileExistsError, match="not empty"):
        collect("fetch", 1, tmp_path / "x", "local/x", progress=False)
    assert (tmp_path / "x" / "file").read_text() == "keep me"


def test_failed_collection_leaves_nothing(tmp_path, monkeypatch):
    import lerobot_casil.bench.collect as mod

    def boom(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(mod, "rollout_expert", boom)
    with pytest.raises(KeyboardInterrupt):
        collect("fetch", 1, tmp_path / "ds", "local/x", progress=False)
    assert not (tmp_path / "ds").exists()
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("obs_type", ["state", "pixels_agent_pos", "pixels_robot_state"])
@pytest.mark.parametrize("env_type", ["casil_fetch", "casil_kitchen", "casil_maze"])
def test_env_passes_gymnasium_checker_and_renders(env_type, obs_type):
    from gymnasium.utils.env_checker import check_env
    from lerobot.envs.configs import EnvConfig

    import lerobot_casil  # noqa: F401  (registers the env types)

    config = EnvConfig.get_choice_class(env_type)(obs_type=obs_type, image_size=32)
    env = config.make_one()
    check_env(env, skip_render_check=True)
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.flags["C_CONTIGUOUS"]
    obs, info = env.reset(seed=0)
    assert set(obs) == set(config.features) - {"action"} and info["is_success"] is False
    assert ("environment_state" in obs) == (obs_type != "pixels_robot_state")  # no object state for a robot's data
    assert env.task  # the goal text LeRobot reads
    env.close()


@pytest.mark.parametrize("env_name", ["kitchen", "maze"])
def test_summed_reward_is_the_subtasks_completed(env_name):
    """lerobot-eval reports the summed reward, so it must be the partial credit the benchmark tables show."""
    spec = ENVS[env_name](False, 96, 0.0, 0)
    env, expert = spec.make_env(), spec.make_expert()
    env.push_prob = 0.05  # perturbed, so that some runs may leave subtasks undone
    obs, info = env.reset(seed=1234)
    expert.reset()
    total, done = 0.0, False
    while not done:
        action, _ = expert.act(env.raw_obs)
        obs, reward, terminated, truncated, info = env.step(action)
        assert reward in (0.0, 1.0)
        total += reward
        done = terminated or truncated
    env.close()
    assert total == info["subtasks_completed"] > 0


def test_kitchen_orders_give_one_task_and_prior_file_per_order_in_that_order(tmp_path):
    """--orders: episodes cycle through the orders, each under its order's task string and prior file, and the
    expert completes the subtasks in that order (its phases are positions in the episode's prior)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_casil.bench.envs.kitchen import kitchen_task

    orders = [[0, 1, 2, 3], [2, 3, 0, 1]]
    root = tmp_path / "orders"
    summary = collect("kitchen", 2, root, "local/orders", orders=orders, episode_length=360, progress=False)
    tasks = [kitchen_task(o)[0] for o in orders]
    assert tasks[0] == KITCHEN_TASK and summary["tasks"] == tasks
    ds = LeRobotDataset("local/orders", root=root)
    episode_tasks = [ds[int(ds.meta.episodes["dataset_from_index"][i])]["task"] for i in range(2)]
    assert episode_tasks == tasks
    priors = load_task_priors(root / DATASET_PRIORS_DIRNAME, tasks)
    assert priors[tasks[1]] == [KITCHEN_PRIORS[i] for i in orders[1]]
    phases = json.loads((root / PHASES_FILENAME).read_text())["1"]
    assert phases[0] == 0 and phases[-1] == 3 and np.all(np.diff(phases) >= 0)


@pytest.mark.parametrize("commanded, credit", [("3120", 4), ("0123", 1)])
def test_kitchen_order_reaches_the_subtasks_in_the_commanded_order(commanded, credit):
    """The expert does 3, 1, 2, 0; an env commanding that order credits all four and succeeds, one commanding
    0123 credits only the microwave (the first of its order, done last) and does not succeed."""
    from lerobot_casil.bench.envs.configs import CasILKitchenEnv
    from lerobot_casil.bench.envs.kitchen import kitchen_task

    spec = ENVS["kitchen"](False, 96, 0.0, 0)
    env = CasILKitchenEnv(order=commanded, episode_length=360).make_one()
    assert env.task == kitchen_task([int(c) for c in commanded])[0]
    expert = spec.make_expert([3, 1, 2, 0])
    env.reset(seed=7)
    done, total = False, 0.0
    while not done:
        action, _ = expert.act(env.raw_obs)
        _, reward, terminated, truncated, info = env.step(action)
        total += reward
        done = terminated or truncated
    env.close()
    assert env.completed == ["slide cabinet", "kettle", "light switch", "microwave"]
    assert total == info["subtasks_in_order"] == credit and info["is_success"] == (credit == 4)


@pytest.mark.parametrize("order", ["0213", "0123", "2013", "3210"])
def test_kitchen_order_survives_the_command_line(order):
    """`lerobot-eval --env.order=0213`: draccus reads the value as YAML, where a leading 0 makes it octal
    (0213 -> 139); the env config still gets the order it was given."""
    import draccus

    from lerobot_casil.bench.envs.configs import CasILKitchenEnv

    assert draccus.parse(CasILKitchenEnv, args=[f"--order={order}"]).order == order


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"env_name": "fetch", "orders": [[0, 1, 2, 3]]}, "only for envs whose subtasks"),
        ({"env_name": "kitchen", "orders": [[0, 1, 2]]}, "each of the subtasks 0..3 once"),
        ({"env_name": "kitchen", "orders": [[0, 1, 1, 3]]}, "each of the subtasks 0..3 once"),
        ({"env_name": "kitchen", "episode_length": 0}, "--episode-length must be at least 1"),
    ],
)
def test_bad_orders_raise_before_anything_is_written(tmp_path, kwargs, match):
    root = tmp_path / "bad"
    with pytest.raises(ValueError, match=match):
        collect(num_episodes=1, root=root, repo_id="local/bad", progress=False, **kwargs)
    assert not root.exists() and not list(tmp_path.iterdir())


def test_robot_state_only_records_no_object_state(tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = tmp_path / "fetch_robot"
    collect("fetch", 2, root, "local/fetch_robot", seed=5, progress=False, robot_state_only=True)
    ds = LeRobotDataset("local/fetch_robot", root=root)
    assert "observation.environment_state" not in ds.meta.features
    assert tuple(ds.meta.features["observation.state"]["shape"]) == (10,)
    assert "observation.environment_state" not in ds[0]
    phases = json.loads((root / PHASES_FILENAME).read_text())
    assert [len(phases[str(e)]) for e in range(2)] == [ds.meta.episodes[e]["length"] for e in range(2)]


@pytest.mark.parametrize("task", ["pick", "push"])
def test_skill_suite_kinematic_task_is_a_dataset_with_priors_and_phases(task, tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_casil.bench.kinematic_tasks import task_info
    from lerobot_casil.bench.skill_suite import SUITE, build_task

    root = build_task(task, tmp_path / task, 3)
    ds = LeRobotDataset(f"local/{task}", root=root)
    assert ds.num_episodes == 3
    assert ("observation.environment_state" in ds.meta.features) == (not SUITE[task].robot_state_only)
    goal, skills = task_info(SUITE[task].expert)
    assert load_task_priors(root / DATASET_PRIORS_DIRNAME, [goal]) == {goal: skills}
    phases = json.loads((root / PHASES_FILENAME).read_text())
    for e in range(3):
        p = np.asarray(phases[str(e)])
        assert len(p) == ds.meta.episodes[e]["length"]
        assert list(np.unique(p)) == list(range(len(skills))) and np.all(np.diff(p) >= 0)  # every skill, in order


def test_skill_suite_split_covers_the_suite_once():
    from lerobot_casil.bench.skill_suite import SUITE

    split = json.loads((REPO / "benchmarks" / "skill_suite_split.json").read_text())
    assert sorted(split["tuning"] + split["test"]) == sorted(SUITE)
    assert not set(split["tuning"]) & set(split["test"])
    assert sum(SUITE[t].robot_state_only for t in SUITE) * 2 >= len(SUITE)  # at least half: robot state only


def test_a_finished_sub_env_stays_frozen_so_lerobot_eval_sums_only_its_own_episode():
    """`lerobot-eval` steps a batch of envs until the last episode ends and sums every episode's rewards one
    step past its end; a sub-env that finished early must then replay its terminal step with reward 0 (LeRobot's
    FreezeAfterEpisodeEnd), not start a new episode whose first reward would be counted."""
    from lerobot.envs.utils import NEW_ROLLOUT_OPTION

    from lerobot_casil.bench.envs.configs import CasILFetchEnv
    from lerobot_casil.bench.experts.fetch import FetchExpert

    vec = CasILFetchEnv().create_envs(n_envs=2)["casil_fetch"][0]
    vec.reset(seed=[0, 1], options={NEW_ROLLOUT_OPTION: True})
    expert = FetchExpert(seed=0)
    expert.reset()
    rewards, ended, end_obs = [], None, None
    for step in range(vec.call("_max_episode_steps")[0]):
        action = np.zeros((2, 4), dtype=np.float32)  # sub-env 1 idles to the time limit
        action[0] = expert.act(vec.envs[0].unwrapped.raw_obs)[0]
        obs, reward, terminated, truncated, _ = vec.step(action)
        rewards.append(reward[0])
        if ended is None and terminated[0]:
            ended, end_obs = step, obs["agent_pos"][0].copy()
        elif ended is not None:
            assert np.array_equal(obs["agent_pos"][0], end_obs)
        if truncated[1]:
            break
    assert ended is not None and ended < step, "the expert's sub-env should finish before the idle one"
    assert all(r == 0.0 for r in rewards[ended + 1:])
    # A new rollout thaws it.
    obs, _ = vec.reset(seed=[2, 3], options={NEW_ROLLOUT_OPTION: True})
    assert not np.array_equal(obs["agent_pos"][0], end_obs)
    vec.close()
