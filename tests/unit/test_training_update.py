"""The cheap parts of the training update: every policy's optimizer preset is LeRobot's Adam with PyTorch's fused
kernel, and `compile_image_encoders` runs the camera backbones through torch.compile, falling back to eager
when it cannot compile. Same training, fewer small ops."""

import logging
from dataclasses import dataclass

import draccus
import pytest
import torch
from lerobot.configs import PreTrainedConfig
from lerobot.optim import AdamConfig, OptimizerConfig
from support.policies import make_any

import lerobot_casil  # noqa: F401  (registers the policy types and the optimizer config)
from lerobot_casil.policies.common.config import FusedAdamConfig


@dataclass
class _TrainConfigPart:
    """The field of LeRobot's TrainPipelineConfig that holds the optimizer (a draccus choice by `type`)."""

    optimizer: OptimizerConfig | None = None


@pytest.mark.parametrize("policy_type", ["casil", "bc", "hbc"])
def test_the_optimizer_preset_is_lerobots_adam_with_the_fused_kernel(policy_type):
    cfg = PreTrainedConfig.get_choice_class(policy_type)(optimizer_lr=3e-4, optimizer_weight_decay=1e-5)
    preset = cfg.get_optimizer_preset()
    assert isinstance(preset, FusedAdamConfig) and preset.type == "adam_fused"
    # lerobot-train saves the preset in train_config.json and parses it back on --resume.
    saved = draccus.encode(_TrainConfigPart(preset))
    assert saved["optimizer"]["type"] == "adam_fused"
    assert draccus.decode(_TrainConfigPart, saved).optimizer == preset
    params = [torch.nn.Parameter(torch.zeros(3))]
    built = preset.build(params)
    assert isinstance(built, torch.optim.Adam) and built.defaults["fused"] is True
    assert built.defaults["lr"] == 3e-4 and built.defaults["weight_decay"] == 1e-5

    plain = PreTrainedConfig.get_choice_class(policy_type)(optimizer_fused=False).get_optimizer_preset()
    assert type(plain) is AdamConfig and plain.type == "adam" and not plain.build(params).defaults["fused"]


def test_fused_adam_trains_a_policy_exactly_as_plain_adam(fetch_dataset):
    """Five steps from the same weights on the same batch: the fused and the plain Adam give the same losses
    (float rounding apart), so the preset change leaves every loss curve where it was. (Weights are compared
    through the losses: a parameter with an exactly-zero true gradient, like an attention key bias, gets an
    Adam step of sign(rounding noise) x lr from either kernel.)"""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.factory import make_pre_post_processors

    losses = {}
    for fused in (True, False):
        policy, meta = make_any("bc", fetch_dataset, optimizer_fused=fused)
        pre, _ = make_pre_post_processors(policy.config, dataset_stats=meta.stats)
        ds = LeRobotDataset("local/casil_fetch", root=fetch_dataset)
        batch = pre(torch.utils.data.default_collate([ds[i] for i in range(0, 64, 2)]))
        optimizer = policy.config.get_optimizer_preset().build(policy.get_optim_params())
        assert optimizer.defaults["fused"] is fused or (not fused and not optimizer.defaults["fused"])
        policy.eval()  # no dropout: the two runs see the same function
        losses[fused] = []
        for _ in range(6):
            loss, _ = policy.forward(batch)
            losses[fused].append(loss.item())
            loss.backward()
            optimizer.step()
            optimizer.zero_grad()
    assert losses[True][-1] < 0.9 * losses[True][0]  # the steps did train
    assert losses[True] == pytest.approx(losses[False], rel=1e-5)


def test_a_backbone_that_cannot_be_compiled_trains_eagerly_with_a_warning(monkeypatch, caplog):
    """No C++ compiler (or an op TorchInductor cannot lower) must not stop a training: the first training-mode
    call warns, names the camera and runs the eager backbone, and later calls do not try again."""
    from lerobot.configs.types import FeatureType, PolicyFeature

    from lerobot_casil.policies.common.encoders import ObservationEncoder

    cfg = PreTrainedConfig.get_choice_class("bc")(
        compile_image_encoders=True,
        input_features={"observation.state": PolicyFeature(FeatureType.STATE, (4,)),
                        "observation.images.top": PolicyFeature(FeatureType.VISUAL, (3, 32, 32))},
        output_features={"action": PolicyFeature(FeatureType.ACTION, (2,))},
    )
    torch.manual_seed(0)
    encoder = ObservationEncoder(cfg)
    attempts = []

    def failing_compile(module, *args, **kwargs):
        def call(*a, **k):
            attempts.append(module)
            raise RuntimeError("InductorError: no working C++ compiler found")
        return call

    monkeypatch.setattr(torch, "compile", failing_compile)
    batch = {"observation.state": torch.randn(2, 5, 4), "observation.images.top": torch.randn(2, 5, 3, 32, 32)}
    encoder.train()
    with caplog.at_level(logging.WARNING):
        out = encoder(batch, (2, 5))
    assert out.shape == (2, 5, cfg.dim_model) and len(attempts) == 1
    assert "observation_images_top" in caplog.text and "eager" in caplog.text
    encoder(batch, (2, 5))
    assert len(attempts) == 1 and not encoder.compile_cameras
    encoder.eval()
    eager = ObservationEncoder(cfg)
    eager.load_state_dict(encoder.state_dict())
    eager.eval()
    torch.testing.assert_close(encoder(batch, (2, 5)), eager(batch, (2, 5)))
