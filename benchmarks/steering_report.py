"""Run-time steering on kitchen: does a trained CasIL follow a commanded skill order, even one the demos never
showed? For each commanded order, `casil-rollout --skill-order ...` on the same evaluation seeds.

    .venv/bin/python benchmarks/steering_report.py --policy.path <kitchen CasIL checkpoint> --episodes 20

Orders (positions in the kitchen prior: 0 microwave, 1 kettle, 2 light switch, 3 slide cabinet): the
generator's own choice, the demos' order commanded, the kettle first (1 0 2 3), the light switch before the
kettle (0 2 1 3), the light first (2 0 1 3), the cabinet first (3 0 1 2) and reversed (3 2 1 0); the table says which of them the
checkpoint's demos show (a dataset from `casil-collect --orders` shows several). Per order: success (all four subtasks, in any order), mean subtasks
completed, and mean number of subtasks completed first and in the commanded order. Writes
`<out>/steering.json` and `<out>/steering.md`; each order's rollouts (JSON; videos with `--videos`) are in
`<work>/<order>/`.
"""

import argparse
import json
import sys
from collections import Counter
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
ORDERS = {"generator": [], "demo order": [0, 1, 2, 3], "kettle first": [1, 0, 2, 3],
          "light before kettle": [0, 2, 1, 3], "light first": [2, 0, 1, 3], "cabinet first": [3, 0, 1, 2],
          "reversed": [3, 2, 1, 0]}


def trained_orders(policy_path: Path) -> list[list[int]]:
    """The subtask orders the checkpoint's training tasks demonstrate (positions in the kitchen prior)."""
    from lerobot_casil.bench.envs.kitchen import KITCHEN_PRIORS

    config = json.loads((policy_path / "config.json").read_text())
    return [[KITCHEN_PRIORS.index(x) for x in priors] for priors in config["task_priors"].values()
            if sorted(priors) == sorted(KITCHEN_PRIORS)]


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--policy.path", dest="policy_path", type=Path, required=True)
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--videos", action="store_true", help="also write the rollout videos")
    p.add_argument("--episode-length", type=int, default=None,
                   help="the env's step limit (default 280; orders other than the demos' take longer)")
    p.add_argument("--work", type=Path, default=REPO / "outputs" / "steering")
    p.add_argument("--out", type=Path, default=REPO / "results" / "steering")
    args = p.parse_args(argv)

    from lerobot_casil.cli.rollout import main as casil_rollout

    seen = trained_orders(args.policy_path)
    rows = []
    for name, order in ORDERS.items():
        folder = args.work / name.replace(" ", "_")
        cmd = ["--policy.path", str(args.policy_path), "--env", "kitchen", "--episodes", str(args.episodes),
               "--out", str(folder)] + ([] if args.videos else ["--no-video"])
        if args.episode_length:
            cmd += ["--episode-length", str(args.episode_length)]
        if order:
            cmd += ["--skill-order", *map(str, order)]
        print(f"[steering_report] {name}: casil-rollout {' '.join(cmd)}", flush=True)
        casil_rollout(cmd)
        summary = json.loads((folder / "summary.json").read_text())
        records = [json.loads(f.read_text()) for f in sorted(folder.glob("episode_*_skills.json"))]
        # How often each subtask was completed, and the commonest order in which they were: what the policy did.
        summary["subtask_counts"] = dict(Counter(x for r in records for x in r["completed_subtasks"]))
        summary["commonest_completed"] = Counter(tuple(r["completed_subtasks"]) for r in records).most_common(1)[0]
        if not order:  # the generator's own order: score it against the demos' order
            from lerobot_casil.bench.rollouts import followed_order

            summary["mean_followed_commanded_subtasks"] = sum(followed_order(r, [0, 1, 2, 3]) for r in records) / len(
                records)
        rows.append({"order_name": name, "order": order, "in_demos": (order or [0, 1, 2, 3]) in seen, **summary})
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "steering.json").write_text(json.dumps({"command": " ".join(sys.argv), "rows": rows}, indent=2))
    lines = [
        "# Kitchen: commanded skill orders", "",
        f"Made by `benchmarks/steering_report.py --policy.path {args.policy_path} --episodes {args.episodes}"
        f"{f' --episode-length {args.episode_length}' if args.episode_length else ''}` "
        f"(evaluation seeds 1000-{999 + args.episodes}). The checkpoint's demos show the orders {seen}. Positions: 0 microwave, 1 kettle, 2 light switch, "
        "3 slide cabinet. 'In order' = subtasks completed first and in the commanded order (for the generator's "
        "own choice: in the demos' order).", "",
        "| order | commanded | in the demos | success | mean subtasks (of 4) | mean subtasks in order "
        "| episodes completing each subtask | commonest completed sequence |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(f"| {r['order_name']} | {r['order'] or '-'} | {'yes' if r['in_demos'] else 'no'} "
                     f"| {100 * r['success_rate']:.1f} % "
                     f"| {r['mean_subtasks_completed']:.2f} | {r['mean_followed_commanded_subtasks']:.2f} "
                     f"| {', '.join(f'{k} {v}' for k, v in sorted(r['subtask_counts'].items())) or 'none'} "
                     f"| {' > '.join(r['commonest_completed'][0]) or 'none'} ({r['commonest_completed'][1]} of "
                     f"{r['episodes']}) |")
    (args.out / "steering.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
