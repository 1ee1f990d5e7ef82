"""Does CasIL's cognition generator follow the order of a prior it was never trained on?

    .venv/bin/python benchmarks/prior_order_report.py --work outputs/prior_order --out results/prior_order

Kitchen demos in 20 of the 24 subtask orders train the policy (one task string and prior per order, oracle
labels from the expert's phases via `casil-annotate --from-expert-phases`, so only the generator is tested).
The 4 held-out orders (0213, 2013, 3012, 3210) are then added to the trained policy from their priors alone
(`add_tasks`, what `--policy.extra_priors_path` does at load time), and on new demos of them, and of 4 seen
orders, the generator's choice at every skill start (the true chain so far, as at run time) is scored against
the prior's next slot. The same with the chain hidden (observations and goal only) and, as the ablation, for a
generator whose prior slots carry no order (no slot position, no place in the to-do list: the prior as a set).
Trained in-process with the config's optimizer preset; one cell per (variant, seed), cached in
`<work>/cells/` so a stopped run resumes. Writes `<out>/prior_order.json` and `<out>/prior_order.md`.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import time
from itertools import permutations
from pathlib import Path
from unittest import mock

import numpy as np
import torch

HELD_OUT = ["0213", "2013", "3012", "3210"]
SEEN_EVAL = ["0123", "1032", "2301", "3120"]


def orders_except(held_out: list[str]) -> list[str]:
    return ["".join(map(str, p)) for p in permutations(range(4)) if "".join(map(str, p)) not in held_out]


def dataset(root: Path, orders: list[str], per_order: int, seed: int) -> Path:
    from lerobot_casil.bench.collect import collect
    from lerobot_casil.cli.annotate import annotate

    if not (root / "meta" / "info.json").exists():
        print(f"[prior_order] collecting {per_order} demos x {len(orders)} orders into {root}", flush=True)
        collect("kitchen", per_order * len(orders), root, "local/kitchen_orders", seed=seed, progress=True,
                orders=[[int(c) for c in o] for o in orders], episode_length=360)
        annotate(root, from_expert_phases=True, text_encoder="hashing", report_dir=root.parent / f"{root.name}_report",
                 repo_id="local/kitchen_orders")
    return root


@contextlib.contextmanager
def order_free_slots():
    """The ablation: prior slots without their order (no slot position, only done / to do / unknown)."""
    from lerobot_casil.policies.casil import cognition as c

    def status_only(status, valid):
        return torch.where(status == c.UNKNOWN, 0, 1 + (status == c.TO_DO).long())

    with mock.patch.object(c, "slot_positions", lambda k, d, device: torch.zeros(k, d, device=device)), \
            mock.patch.object(c, "chain_codes", status_only):
        yield


def train(root: Path, steps: int, seed: int, batch_size: int, text_encoder: str):
    from lerobot.configs import PreTrainedConfig
    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata
    from lerobot.policies.factory import make_policy, make_pre_post_processors
    from lerobot.utils.collate import lerobot_collate_fn

    import lerobot_casil  # noqa: F401

    meta = LeRobotDatasetMetadata("local/kitchen_orders", root=root)
    torch.manual_seed(seed)
    config = PreTrainedConfig.get_choice_class("casil")(device="cpu", push_to_hub=False, aligner="annotations",
                                                        text_encoder=text_encoder)
    policy = make_policy(config, ds_meta=meta)
    ds = LeRobotDataset("local/kitchen_orders", root=root, delta_timestamps=resolve_delta_timestamps(config, meta))
    pre, _ = make_pre_post_processors(config, dataset_stats=meta.stats)
    loader = torch.utils.data.DataLoader(ds, batch_size=batch_size, shuffle=True, drop_last=True, num_workers=0,
                                         collate_fn=lerobot_collate_fn, generator=torch.Generator().manual_seed(seed))
    optimizer = config.get_optimizer_preset().build(policy.get_optim_params())
    policy.train()
    step, t0, it = 0, time.time(), iter(loader)
    while step < steps:
        try:
            batch = next(it)
        except StopIteration:
            it = iter(loader)
            continue
        loss, out = policy.forward(pre(batch))
        optimizer.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(policy.parameters(), config.optimizer_grad_clip_norm)
        optimizer.step()
        step += 1
        if step % 250 == 0 or step == steps:
            print(f"[prior_order] step {step}/{steps} loss {loss.item():.3f} cognition_acc {out['cognition_acc']:.3f} "
                  f"({time.time() - t0:.0f} s)", flush=True)
    return policy, pre


@torch.no_grad()
def decision_accuracy(policy, pre, root: Path) -> dict:
    """Per order of the held-out demos: share of skill starts where the generator picks the prior's slot, with
    the true chain so far and with the chain hidden."""
    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata
    from lerobot.utils.collate import lerobot_collate_fn

    from lerobot_casil.bench.envs.kitchen import kitchen_task

    meta = LeRobotDatasetMetadata("local/kitchen_orders", root=root)
    policy.attach_dataset(meta)
    deltas = resolve_delta_timestamps(policy.config, meta)
    ds = LeRobotDataset("local/kitchen_orders", root=root, delta_timestamps=deltas)
    t = policy.targets
    starts = [i for i in range(len(ds)) if int(t.start[i]) == int(t.frame[i])]
    policy.eval()
    result = {}
    rows = {"known": [], "hidden": []}
    for chunk in range(0, len(starts), 64):
        batch = pre(lerobot_collate_fn([ds[i] for i in starts[chunk : chunk + 64]]))
        for key, hide in (("known", False), ("hidden", True)):
            aligned, predicted = policy.cognition_predictions(batch, hide_chain=hide)
            rows[key].append((aligned == predicted).numpy())
    right = {k: np.concatenate(v) for k, v in rows.items()}
    index = torch.tensor(starts)
    task_of_start = [policy.tasks[int(x)] for x in t.task[index]]
    position = t.position[index].numpy()
    by_task = {kitchen_task([int(c) for c in o])[0]: o for o in HELD_OUT + SEEN_EVAL}
    for order in sorted(set(by_task[x] for x in task_of_start)):
        mask = np.array([by_task[x] == order for x in task_of_start])
        result[order] = {
            "known": float(right["known"][mask].mean()),
            "hidden": float(right["hidden"][mask].mean()),
            "known_by_slot": [float(right["known"][mask & (position == k)].mean()) for k in range(4)],
            "starts": int(mask.sum()),
        }
    return result


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--work", type=Path, default=Path("outputs/prior_order"))
    p.add_argument("--out", type=Path, default=Path("results/prior_order"))
    p.add_argument("--demos-per-order", type=int, default=5)
    p.add_argument("--eval-demos-per-order", type=int, default=5)
    p.add_argument("--steps", type=int, default=1500)
    p.add_argument("--batch-size", type=int, default=32)
    p.add_argument("--seeds", type=int, nargs="+", default=[0])
    p.add_argument("--variants", nargs="+", default=["ordered_slots", "order_free_slots"])
    p.add_argument("--text-encoder", default="sentence-transformers/all-MiniLM-L6-v2")
    args = p.parse_args()

    from lerobot_casil.bench.envs.kitchen import kitchen_task

    train_root = dataset(args.work / "train", orders_except(HELD_OUT), args.demos_per_order, seed=0)
    eval_root = dataset(args.work / "eval", HELD_OUT + SEEN_EVAL, args.eval_demos_per_order, seed=1)
    cells_dir = args.work / "cells"
    cells_dir.mkdir(parents=True, exist_ok=True)
    cells = {}
    for variant in args.variants:
        for seed in args.seeds:
            path = cells_dir / f"{variant}_seed{seed}_{args.steps}steps.json"
            if path.exists():
                cells[path.stem] = json.loads(path.read_text())
                continue
            ablation = order_free_slots() if variant == "order_free_slots" else contextlib.nullcontext()
            with ablation:
                t0 = time.time()
                policy, pre = train(train_root, args.steps, seed, args.batch_size, args.text_encoder)
                policy.add_tasks(dict(kitchen_task([int(c) for c in o]) for o in HELD_OUT))
                cell = {"variant": variant, "seed": seed, "steps": args.steps,
                        "train_minutes": (time.time() - t0) / 60, "orders": decision_accuracy(policy, pre, eval_root)}
            path.write_text(json.dumps(cell, indent=2))
            cells[path.stem] = cell
            print(f"[prior_order] {path.stem}: {json.dumps(cell['orders'])}", flush=True)

    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "prior_order.json").write_text(json.dumps(cells, indent=2))
    lines = ["| variant | seed | order | seen in training | starts | next slot right, chain known | by slot 1/2/3/4 "
             "| chain hidden |", "|---|---|---|---|---|---|---|---|"]
    for cell in cells.values():
        for order, r in cell["orders"].items():
            slots = " / ".join(f"{100 * x:.0f}" for x in r["known_by_slot"])
            lines.append(f"| {cell['variant']} | {cell['seed']} | {order} | {'no' if order in HELD_OUT else 'yes'} | "
                         f"{r['starts']} | {100 * r['known']:.1f} % | {slots} | {100 * r['hidden']:.1f} % |")
    summary = ["| variant | orders | seeds | next slot right, chain known (mean +- std over seeds) "
               "| first / 2nd / 3rd / 4th decision | chain hidden |", "|---|---|---|---|---|---|"]
    for variant in args.variants:
        runs = [c for c in cells.values() if c["variant"] == variant and c["steps"] == args.steps]
        for label, group in ((f"held out ({', '.join(HELD_OUT)})", HELD_OUT), (f"seen ({', '.join(SEEN_EVAL)})", SEEN_EVAL)):
            known = [np.mean([c["orders"][o]["known"] for o in group]) for c in runs]
            hidden = [np.mean([c["orders"][o]["hidden"] for o in group]) for c in runs]
            by_slot = np.mean([[c["orders"][o]["known_by_slot"] for o in group] for c in runs], axis=(0, 1))
            summary.append(f"| {variant} | {label} | {len(runs)} "
                           f"| {100 * np.mean(known):.1f} +- {100 * np.std(known):.1f} % "
                           f"| {' / '.join(f'{100 * x:.0f}' for x in by_slot)} % "
                           f"| {100 * np.mean(hidden):.1f} +- {100 * np.std(hidden):.1f} % |")
    lines = summary + ["", "Per cell:", ""] + lines
    (args.out / "prior_order.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
