"""`compile_image_encoders`: the camera backbones trained through torch.compile (TorchInductor) give the losses of
eager training, the checkpoint is the eager one's (same keys), and a rollout never runs the compiled code."""

import pytest
import torch
from support.policies import make_casil


@pytest.fixture(scope="module")
def camera_dataset(tmp_path_factory):
    from lerobot_casil.bench.collect import collect

    root = tmp_path_factory.mktemp("data") / "fetch_camera"
    collect("fetch", 2, root, "local/casil_fetch", images=True, image_size=32, progress=False)
    return root


def _train(policy, meta, root, steps: int) -> list[float]:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.factory import make_pre_post_processors

    pre, _ = make_pre_post_processors(policy.config, dataset_stats=meta.stats)
    ds = LeRobotDataset("local/casil_fetch", root=root)
    batch = pre(torch.utils.data.default_collate([ds[i] for i in range(0, 48, 3)]))
    optimizer = policy.config.get_optimizer_preset().build(policy.get_optim_params())
    policy.train()
    torch.manual_seed(1)  # the same dropout masks and chain dropout in both runs
    losses = []
    for _ in range(steps):
        loss, _ = policy.forward(batch)
        losses.append(loss.item())
        loss.backward()
        optimizer.step()
        optimizer.zero_grad()
    return losses


def test_compiled_camera_backbones_train_like_eager_ones(camera_dataset):
    eager, meta = make_casil(camera_dataset)
    compiled, _ = make_casil(camera_dataset, compile_image_encoders=True)
    assert eager.state_dict().keys() == compiled.state_dict().keys()
    eager_losses = _train(eager, meta, camera_dataset, 3)
    compiled_losses = _train(compiled, meta, camera_dataset, 3)
    encoder = compiled.obs_encoder
    assert encoder.compile_cameras and set(encoder._compiled_cameras) == {"observation_image"}
    assert compiled_losses == pytest.approx(eager_losses, rel=1e-4)
    assert compiled.state_dict().keys() == eager.state_dict().keys()

    # A rollout (eval mode, batch 1) stays eager: it never waits for a compilation of a new batch shape.
    calls = []
    wrapped = encoder._compiled_cameras["observation_image"]
    encoder._compiled_cameras["observation_image"] = lambda x: calls.append(x.shape) or wrapped(x)
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.factory import make_pre_post_processors

    pre, _ = make_pre_post_processors(compiled.config, dataset_stats=meta.stats)
    frame = LeRobotDataset("local/casil_fetch", root=camera_dataset)[0]
    obs = pre({**{k: v[None] for k, v in frame.items() if k.startswith("observation.")}, "task": [frame["task"]]})
    compiled.eval()
    compiled.reset()
    with torch.inference_mode():
        action = compiled.select_action(obs)
    assert action.shape == (1, meta.features["action"]["shape"][0]) and calls == []
