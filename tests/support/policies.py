"""Helpers the tests share: build a policy as lerobot-train does, train it in-process, roll it out on Fetch,
and check that a reload in a fresh process acts identically."""

from pathlib import Path

import torch


def make_any(policy_type: str, root, seed: int = 0, **overrides):
    """A fresh policy of `policy_type` for the dataset at `root`, built the way lerobot-train builds it, with
    weights drawn from `seed` (so a test's outcome does not depend on which tests ran before it)."""
    from lerobot.configs import PreTrainedConfig
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
    from lerobot.policies.factory import make_policy

    import lerobot_casil  # noqa: F401  (registers the policy types)

    meta = LeRobotDatasetMetadata("local/casil_fetch", root=root)
    kwargs = {"device": "cpu", "push_to_hub": False, **overrides}
    torch.manual_seed(seed)
    return make_policy(PreTrainedConfig.get_choice_class(policy_type)(**kwargs), ds_meta=meta), meta


def make_casil(root, **overrides):
    """A fresh CasIL policy (with the weightless hashing text encoder) for the dataset at `root`."""
    return make_any("casil", root, **{"text_encoder": "hashing", **overrides})


def rollout(policy, stats, steps=25, seed=3, obs_type="state", probe=None, reset=True):
    """Run `policy` on the Fetch env through its pre/post-processors (`reset=False`: keep what was set on the
    policy since its last reset, e.g. skill commands).

    Returns the actions (steps, action_dim) and, per step, `probe(policy)` (None when no probe is given).
    """
    import numpy as np
    from lerobot.envs.utils import preprocess_observation
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_casil.bench.envs.fetch import FetchPickPlaceEnv

    pre, post = make_pre_post_processors(policy.config, dataset_stats=stats)
    env = FetchPickPlaceEnv(obs_type=obs_type)
    obs, _ = env.reset(seed=seed)
    if reset:
        policy.reset()
    actions, probes = [], []
    for _ in range(steps):
        batch = preprocess_observation({k: v[None] for k, v in obs.items()})
        batch["task"] = [env.task]
        action = post(policy.select_action(pre(batch)))
        actions.append(action.numpy()[0])
        probes.append(probe(policy) if probe else None)
        obs, *_ = env.step(action.numpy()[0])
    return np.array(actions), probes


def assert_reload_gives_identical_actions(policy, stats, tmp_path):
    """Save `policy`, reload it in a fresh Python process (as lerobot-eval does), compare a rollout's actions."""
    assert_reloads_give_identical_actions([(policy, stats)], tmp_path)


def assert_reloads_give_identical_actions(policies, tmp_path):
    """`assert_reload_gives_identical_actions` for several (policy, stats) pairs, all reloaded in one fresh
    process (a process start costs more than the rollouts)."""
    import json
    import subprocess
    import sys

    import numpy as np

    cases = []
    for i, (policy, stats) in enumerate(policies):
        case = tmp_path / f"case{i}"
        policy.save_pretrained(case / "ckpt")
        actions, _ = rollout(policy, stats)
        np.save(case / "expected.npy", actions)
        (case / "stats.json").write_text(
            json.dumps({k: {s: np.asarray(v).tolist() for s, v in d.items()} for k, d in stats.items()})
        )
        cases.append((policy.name, str(case)))
    script = f"""
import json, sys
import numpy as np
from lerobot.policies.factory import get_policy_class
import lerobot_policy_casil  # the plugin registers itself on import, as in lerobot-eval
sys.path.insert(0, {str(Path(__file__).parents[1])!r})
from support.policies import rollout
for name, case in {cases!r}:
    stats = {{k: {{s: np.array(v) for s, v in d.items()}} for k, d in json.load(open(case + "/stats.json")).items()}}
    policy = get_policy_class(name).from_pretrained(case + "/ckpt")
    actions, _ = rollout(policy, stats)
    expected = np.load(case + "/expected.npy")
    assert np.array_equal(actions, expected), (name, np.abs(actions - expected).max())
    print("IDENTICAL", name)
"""
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
    assert out.stdout.count("IDENTICAL") == len(cases), out.stderr[-3000:]


def train_steps(policy, meta, root, steps: int, batch_size: int = 32, seed: int = 0, lr: float = 1e-3):
    """Train `policy` in-process for `steps` steps (as lerobot-train steps it); returns the per-step outputs (loss plus the policy's logs)."""
    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.factory import make_pre_post_processors

    torch.manual_seed(seed)
    ds = LeRobotDataset(
        "local/casil_fetch", root=root, delta_timestamps=resolve_delta_timestamps(policy.config, meta)
    )
    pre, _ = make_pre_post_processors(policy.config, dataset_stats=meta.stats)
    gen = torch.Generator().manual_seed(seed)
    from lerobot.utils.collate import lerobot_collate_fn

    collate = lerobot_collate_fn if ds.meta.has_language_columns else None  # as lerobot-train does
    loader = torch.utils.data.DataLoader(
        ds, batch_size=batch_size, shuffle=True, generator=gen, drop_last=True, collate_fn=collate
    )
    opt = torch.optim.Adam(policy.parameters(), lr=lr)
    policy.train()
    history = []
    it = iter(loader)
    for _ in range(steps):
        try:
            batch = next(it)
        except StopIteration:
            it = iter(loader)
            batch = next(it)
        loss, out = policy.forward(pre(batch))
        opt.zero_grad()
        loss.backward()
        opt.step()
        policy.update()  # as LeRobot's trainer does after each step (the weight average, where it is on)
        history.append({"loss": loss.item(), **out})
    policy.eval()
    return history
