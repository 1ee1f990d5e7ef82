"""The action head (`action_loss`): regression ("mse", "l1") or a Gaussian mixture ("gmm") read by its likeliest
component, shared by CasIL's low level and BC. Bad settings are rows of the bad-input table (test_bad_input.py)."""

import pytest
import torch

import lerobot_casil  # noqa: F401  (registers the policy types)
from lerobot_casil.policies.common.action_head import ActionHead
from support.policies import assert_reloads_give_identical_actions, make_any, make_casil, train_steps


def _fit(head: ActionHead, share_up: float = 0.7, steps: int = 400) -> torch.Tensor:
    """Train `head` on one input whose demos go up (+1) in `share_up` of the cases and down (-1) otherwise, in
    the first action dimension (the second is 0.5 throughout); returns the action it then takes."""
    torch.manual_seed(0)
    hidden = torch.randn(1, 1, head.in_features)
    n = 200
    up = torch.rand(n) < share_up
    target = torch.stack([torch.where(up, 1.0, -1.0), torch.full((n,), 0.5)], -1)[:, None]  # (n, 1, 2)
    target = target + 0.02 * torch.randn_like(target)
    valid = torch.ones(n, 1, dtype=torch.bool)
    opt = torch.optim.Adam(head.parameters(), lr=0.03)
    for _ in range(steps):
        loss = head.loss(head(hidden.expand(n, 1, -1)), target, valid)
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        return head.actions(head(hidden))[0, 0]


def test_a_mixture_head_acts_like_one_of_the_demos_where_a_regression_averages_them():
    mse = _fit(ActionHead(8, 2, "mse"))
    assert mse[0].item() == pytest.approx(0.4, abs=0.1)  # 0.7 x 1 + 0.3 x -1: neither thing the demos did
    gmm = _fit(ActionHead(8, 2, "gmm", mixtures=3))
    assert gmm[0].item() == pytest.approx(1.0, abs=0.1)  # the likelier of the two
    assert gmm[1].item() == pytest.approx(0.5, abs=0.1)
    # The mechanism is the mixture: one component is a Gaussian of learnt width, whose mean is the average again.
    single = _fit(ActionHead(8, 2, "gmm", mixtures=1))
    assert single[0].item() == pytest.approx(0.4, abs=0.1)
    # l1 regresses to the median, which for a 70 / 30 split is the majority's action too
    assert _fit(ActionHead(8, 2, "l1"))[0].item() == pytest.approx(1.0, abs=0.1)


@pytest.mark.parametrize("kind", ["mse", "l1", "gmm"])
def test_the_loss_ignores_padded_steps(kind):
    torch.manual_seed(0)
    head = ActionHead(8, 3, kind)
    raw = head(torch.randn(4, 5, 8))
    target = torch.randn(4, 5, 3)
    valid = torch.rand(4, 5) > 0.4
    changed = torch.where(valid[..., None], target, target + 100.0)
    assert torch.isfinite(head.loss(raw, target, valid))
    torch.testing.assert_close(head.loss(raw, target, valid), head.loss(raw, changed, valid))
    assert head.actions(raw).shape == (4, 5, 3)


def test_mixture_policies_train_and_reload_to_identical_actions(fetch_dataset, tmp_path):
    casil, casil_meta = make_casil(fetch_dataset, action_loss="gmm", action_mixtures=3)
    bc, bc_meta = make_any("bc", fetch_dataset, text_encoder="hashing", action_loss="gmm", action_mixtures=3)
    for policy, meta in ((casil, casil_meta), (bc, bc_meta)):
        losses = [h["action_loss"] for h in train_steps(policy, meta, fetch_dataset, steps=40)]
        assert sum(losses[-5:]) / 5 < sum(losses[:5]) / 5 - 0.2, (policy.name, losses)  # the likelihood rises
    assert_reloads_give_identical_actions([(casil, casil_meta.stats), (bc, bc_meta.stats)], tmp_path)
