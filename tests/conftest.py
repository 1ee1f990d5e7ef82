"""Shared fixtures: a small Fetch dataset collected once per session, offline, and helpers to train in-process."""

import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("MUJOCO_GL", "egl")

from pathlib import Path  # noqa: E402

import pytest  # noqa: E402
import torch  # noqa: E402


@pytest.fixture(scope="session", autouse=True)
def _alignment_cache(tmp_path_factory):
    os.environ["CASIL_CACHE_DIR"] = str(tmp_path_factory.mktemp("alignment_cache"))


@pytest.fixture(scope="session")
def fetch_dataset(tmp_path_factory) -> Path:
    """12 successful Fetch expert episodes (state only) with their prior file and phase file."""
    from lerobot_casil.collect import collect

    root = tmp_path_factory.mktemp("data") / "casil_fetch"
    collect("fetch", 12, root, "local/casil_fetch", seed=0, progress=False)
    return root


def make_casil(root, **overrides):
    """A fresh CasIL policy for the dataset at `root`, built the way lerobot-train builds it."""
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
    from lerobot.policies.factory import make_policy

    from lerobot_casil.policies.casil.configuration_casil import CasILConfig

    meta = LeRobotDatasetMetadata("local/casil_fetch", root=root)
    kwargs = {"device": "cpu", "text_encoder": "hashing", "push_to_hub": False, **overrides}
    return make_policy(CasILConfig(**kwargs), ds_meta=meta), meta


def train_steps(policy, meta, root, steps: int, batch_size: int = 32, seed: int = 0, lr: float = 1e-3):
    """Train `policy` in-process for `steps` steps; returns the per-step outputs (loss plus the policy's logs)."""
    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.factory import make_pre_post_processors

    torch.manual_seed(seed)
    ds = LeRobotDataset(
        "local/casil_fetch", root=root, delta_timestamps=resolve_delta_timestamps(policy.config, meta)
    )
    pre, _ = make_pre_post_processors(policy.config, dataset_stats=meta.stats)
    gen = torch.Generator().manual_seed(seed)
    loader = torch.utils.data.DataLoader(ds, batch_size=batch_size, shuffle=True, generator=gen, drop_last=True)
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
        history.append({"loss": loss.item(), **out})
    policy.eval()
    return history
