"""`state_noise_std`: Gaussian noise on the low-dimensional inputs in training only, shared by every policy."""

import math

import pytest
import torch
from lerobot.configs import PreTrainedConfig
from lerobot.configs.types import FeatureType, PolicyFeature

import lerobot_casil  # noqa: F401  (registers the policy types)
from lerobot_casil.policies.common.encoders import ObservationEncoder

FEATURES = {
    "input_features": {"observation.state": PolicyFeature(FeatureType.STATE, (4,)),
                       "observation.environment_state": PolicyFeature(FeatureType.ENV, (3,))},
    "output_features": {"action": PolicyFeature(FeatureType.ACTION, (2,))},
}


def _inputs_seen(policy_type: str, std: float, training: bool) -> tuple[torch.Tensor, torch.Tensor]:
    """(the inputs the encoder's MLP receives, the clean inputs) for one batch, with the MLP made the identity."""
    cfg = PreTrainedConfig.get_choice_class(policy_type)(state_noise_std=std, dropout=0.0, **FEATURES)
    encoder = ObservationEncoder(cfg)
    encoder.mlp = torch.nn.Identity()
    encoder.train(training)
    torch.manual_seed(0)
    batch = {"observation.state": torch.randn(64, 8, 4), "observation.environment_state": torch.randn(64, 8, 3)}
    clean = torch.cat([batch["observation.state"], batch["observation.environment_state"]], dim=-1)
    return encoder(batch, (64, 8)), clean


@pytest.mark.parametrize("policy_type", ["casil", "bc", "hbc"])
def test_training_inputs_carry_noise_of_the_set_std_and_evaluation_inputs_none(policy_type):
    seen, clean = _inputs_seen(policy_type, 0.3, training=True)
    noise = seen - clean
    assert noise.abs().min() > 0  # every step of every feature, state and environment state alike
    assert noise.std().item() == pytest.approx(0.3, rel=0.05)
    assert abs(noise.mean().item()) < 0.3 * 4 / math.sqrt(noise.numel())
    for training, std in ((False, 0.3), (True, 0.0)):
        seen, clean = _inputs_seen(policy_type, std, training)
        torch.testing.assert_close(seen, clean, rtol=0, atol=0)


def test_a_negative_or_nan_noise_level_is_a_config_error():
    for bad in (-0.1, float("nan")):
        with pytest.raises(ValueError, match="state_noise_std"):
            PreTrainedConfig.get_choice_class("casil")(state_noise_std=bad, **FEATURES)
