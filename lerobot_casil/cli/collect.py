"""`casil-collect`: record scripted-expert demonstrations into a new LeRobotDataset (see `lerobot_casil.bench.collect`)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from lerobot_casil.bench.collect import ENVS, collect

def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="casil-collect", description=__doc__.split("\n\n")[0])
    p.add_argument("--env", default="fetch", choices=sorted(ENVS))
    p.add_argument("--num-episodes", type=int, default=20)
    p.add_argument("--root", type=Path, required=True, help="new (non-existent or empty) dataset folder")
    p.add_argument("--repo-id", default=None, help="dataset repo_id (default local/casil_<env>)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--images", action="store_true", help="also record a camera image (observation.image)")
    p.add_argument("--videos", action="store_true",
                   help="with --images: store the camera as an MP4 video feature (LeRobot's use_videos, what "
                        "lerobot-record writes) instead of PNG frames in the parquet files")
    p.add_argument("--image-size", type=int, default=96)
    p.add_argument("--expert-noise", type=float, default=0.05, help="std of the expert's action noise")
    p.add_argument("--orders", nargs="+", default=None, metavar="ORDER",
                   help="kitchen only: subtask orders to demonstrate, each as digits (0 microwave, 1 kettle, "
                        "2 light switch, 3 slide cabinet), e.g. --orders 0123 1023; one task per order, "
                        "episodes cycle through them")
    p.add_argument("--episode-length", type=int, default=None,
                   help="the env's step limit (default: the env's own; orders other than 0123 need ~360 on kitchen)")
    p.add_argument("--robot-state-only", action="store_true",
                   help="record only the robot's own state (observation.state) and actions, no "
                        "observation.environment_state (object/landmark state), like most real LeRobot datasets")
    args = p.parse_args(argv)
    if args.videos and not args.images:
        p.error("--videos stores the camera as video; add --images to record one")
    orders = None
    if args.orders:
        bad = [o for o in args.orders if not o.isdigit()]
        if bad:
            p.error(f"--orders takes digit strings such as 0123, got {bad}")
        orders = [[int(c) for c in o] for o in args.orders]
    try:
        s = collect(
            args.env,
            args.num_episodes,
            args.root,
            args.repo_id or f"local/casil_{args.env}",
            seed=args.seed,
            images=args.images,
            videos=args.videos,
            image_size=args.image_size,
            expert_noise=args.expert_noise,
            orders=orders,
            episode_length=args.episode_length,
            robot_state_only=args.robot_state_only,
        )
    except (FileExistsError, ValueError, RuntimeError) as e:
        print(f"casil-collect: error: {e}", file=sys.stderr)
        sys.exit(2)
    print(
        f"Collected {s['episodes']} episodes of {s['env']} into {s['root']} "
        f"({s['attempts']} attempts, rejection rate {s['rejection_rate']:.1%}, mean length {s['mean_length']:.1f})"
    )


if __name__ == "__main__":
    main()
