"""`casil-card`: write the model card of a saved CasIL checkpoint folder (see `lerobot_casil.policies.casil.model_card`)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from lerobot_casil.policies.casil.model_card import ALIGNMENT_SUMMARY_FILENAME, build_model_card

def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="casil-card", description="Write the model card (README.md) of a saved CasIL "
                                "checkpoint folder, with lerobot-eval results if given.")
    p.add_argument("checkpoint", type=Path, help="folder with config.json and model.safetensors")
    p.add_argument("--eval-info", type=Path, nargs="*", default=[],
                   help="eval_info.json files written by lerobot-eval (one table row each)")
    p.add_argument("--dataset-repo-id", default=None, help="dataset the policy was trained on (card metadata)")
    args = p.parse_args(argv)

    from lerobot.configs import PreTrainedConfig

    import lerobot_casil  # noqa: F401  (registers the policy types)

    if not (args.checkpoint / "config.json").is_file():
        raise SystemExit(f"casil-card: {args.checkpoint} has no config.json; give a saved checkpoint folder "
                         "(e.g. outputs/train/<run>/checkpoints/last/pretrained_model).")
    config = PreTrainedConfig.from_pretrained(args.checkpoint)
    if config.type != "casil":
        raise SystemExit(f"casil-card: {args.checkpoint} holds a {config.type!r} policy, not casil.")
    summary_path = args.checkpoint / ALIGNMENT_SUMMARY_FILENAME
    summary = json.loads(summary_path.read_text()) if summary_path.is_file() else None
    eval_infos = {}
    for path in args.eval_info:
        if not path.is_file():
            raise SystemExit(f"casil-card: no eval_info file at {path}")
        eval_infos[path.parent.name or path.stem] = json.loads(path.read_text())
    cfg = None
    repo = args.dataset_repo_id
    if (args.checkpoint / "train_config.json").is_file():  # lerobot-train checkpoints carry their train config
        from lerobot.configs.train import TrainPipelineConfig

        try:
            cfg = TrainPipelineConfig.from_pretrained(args.checkpoint)
            repo = repo or cfg.dataset.repo_id
        except Exception as e:  # noqa: BLE001  (an unreadable train config only loses the "trained with" line)
            print(f"casil-card: could not read {args.checkpoint / 'train_config.json'} ({e}); card without it")
    card = build_model_card(config, repo or "unknown", config.license, config.tags, cfg, None, summary, eval_infos)
    out = args.checkpoint / "README.md"
    tmp = out.with_suffix(".md.tmp")
    card.save(str(tmp))
    tmp.replace(out)
    print(f"casil-card: wrote {out}")


if __name__ == "__main__":
    main()
