"""The cognition generator follows the order of the prior it is given, also an order it never saw.

A point mass visits three marked places, one skill per place; the demos use 4 of the 6 orders (one task and
prior per order). Added afterwards from their priors alone (`add_tasks`), the 2 held-out orders are new tasks,
and at every skill start of their held-out demos (true chain so far) the generator must pick the prior's next
slot. The held-out orders are chosen so that the options run so far never determine the next one: after the
red mark the seen orders always go to green, after blue always to green, so only the prior's order says red ->
blue and blue -> red.
"""

import numpy as np
import pytest
import torch

from lerobot_casil.bench.collect import write_demo_dataset
from lerobot_casil.cli.annotate import annotate

PLACES = {"red": (0.8, 0.0), "green": (-0.4, 0.7), "blue": (-0.4, -0.7)}
SEEN = [("red", "green", "blue"), ("green", "red", "blue"), ("green", "blue", "red"), ("blue", "green", "red")]
UNSEEN = [("red", "blue", "green"), ("blue", "red", "green")]
FEATURES = {
    "observation.state": {"dtype": "float32", "shape": (2,), "names": ["x", "y"]},
    "action": {"dtype": "float32", "shape": (2,), "names": ["vx", "vy"]},
}


def task_of(order) -> tuple[str, list[str]]:
    return f"Visit the {order[0]}, then the {order[1]}, then the {order[2]} mark.", [
        f"Go to the {colour} mark." for colour in order
    ]


def demo(order, rng):
    pos, frames, phases = rng.normal(0.0, 0.05, 2), [], []
    for k, colour in enumerate(order):
        target = np.array(PLACES[colour]) + rng.normal(0.0, 0.02, 2)
        for _ in range(60):
            if np.linalg.norm(target - pos) < 0.05:
                break
            action = np.clip(4.0 * (target - pos), -1, 1) + rng.normal(0.0, 0.05, 2)
            frames.append({"observation.state": pos.astype(np.float32), "action": action.astype(np.float32)})
            phases.append(k)
            pos = pos + 0.08 * action
    return task_of(order)[0], frames, phases


def write_orders(root, orders, demos_per_order, seed):
    rng = np.random.default_rng(seed)
    episodes = [demo(order, rng) for _ in range(demos_per_order) for order in orders]
    write_demo_dataset(root, "local/marks", 25, "point", FEATURES, episodes, dict(task_of(o) for o in orders))
    annotate(root, aligner="uniform", from_expert_phases=True, text_encoder="hashing", report_dir=root.parent / "r")


def next_slot_accuracy(policy, root) -> float:
    """Share of the held-out demos' skill starts where the generator (true chain) picks the prior's slot."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata
    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.policies.factory import make_pre_post_processors

    meta = LeRobotDatasetMetadata("local/marks", root=root)
    policy.attach_dataset(meta)
    ds = LeRobotDataset("local/marks", root=root, delta_timestamps=resolve_delta_timestamps(policy.config, meta))
    starts = [i for i in range(len(ds)) if int(policy.targets.start[i]) == int(policy.targets.frame[i])]
    pre, _ = make_pre_post_processors(policy.config, dataset_stats=meta.stats)
    from lerobot.utils.collate import lerobot_collate_fn

    batch = pre(lerobot_collate_fn([ds[i] for i in starts]))
    policy.eval()
    aligned, predicted = policy.cognition_predictions(batch)
    return float((aligned == predicted).float().mean())


@pytest.fixture(scope="module")
def marks(tmp_path_factory):
    base = tmp_path_factory.mktemp("marks")
    write_orders(base / "train", SEEN, demos_per_order=12, seed=0)
    write_orders(base / "held_out", UNSEEN, demos_per_order=5, seed=1)
    return base


def trained_generator(root):
    from support.policies import make_casil, train_steps

    policy, meta = make_casil(root, aligner="annotations", history_length=8, dim_model=64, dim_feedforward=128)
    history = train_steps(policy, meta, root, steps=250, batch_size=32, lr=2e-3)
    assert history[-1]["cognition_loss"] < history[0]["cognition_loss"]
    policy.add_tasks(dict(task_of(o) for o in UNSEEN))
    return policy


def test_generator_picks_the_next_slot_of_priors_in_unseen_orders(marks):
    policy = trained_generator(marks / "train")
    accuracy = next_slot_accuracy(policy, marks / "held_out")
    print("next-slot accuracy, unseen orders:", accuracy)
    assert accuracy == 1.0


def test_without_slot_positions_unseen_orders_are_not_followed(marks, monkeypatch):
    from lerobot_casil.policies.casil import cognition

    # The mutation: the prior's slots lose their place in the prior (the generator sees them as a set, each
    # marked only done / to do / unknown).
    monkeypatch.setattr(cognition, "slot_positions", lambda k, d, device: torch.zeros(k, d, device=device))
    monkeypatch.setattr(cognition, "chain_codes", lambda status, valid: torch.where(
        status == cognition.UNKNOWN, 0, 1 + (status == cognition.TO_DO).long()))
    policy = trained_generator(marks / "train")
    accuracy = next_slot_accuracy(policy, marks / "held_out")
    print("next-slot accuracy without slot positions:", accuracy)
    assert accuracy < 0.8
