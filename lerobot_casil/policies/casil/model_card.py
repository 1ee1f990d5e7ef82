"""The Hub model card of a CasIL checkpoint: LeRobot's card plus what makes CasIL readable, its skills.

`CasILPolicy.generate_model_card` (called by `lerobot-train ... --policy.push_to_hub=true`) builds it from the
policy; `casil-card` rebuilds it for a saved checkpoint folder, e.g. once `lerobot-eval` results exist:

    casil-card outputs/train/casil/checkpoints/last/pretrained_model --eval-info outputs/eval/casil/eval_info.json
    hf upload <user>/<repo> outputs/train/casil/checkpoints/last/pretrained_model

Sections added to LeRobot's card: the tasks and their cognition priors, how the training demos were split into
those skills (the aligner, mean skill starts and durations, and the error against the expert's true phases when
the dataset had them), the evaluation table (from `lerobot-eval`'s eval_info.json files, when given), how to
reproduce and how to steer the skills. The Hub's card validation needs the network; offline it is skipped with
a warning, never a crash.
"""

from __future__ import annotations

import logging
from pathlib import Path

from huggingface_hub import ModelCard, ModelCardData

logger = logging.getLogger(__name__)
ALIGNMENT_SUMMARY_FILENAME = "alignment_summary.json"  # written next to model.safetensors at training time
LEROBOT_FIRST_SECTION = "## Model Details"  # LeRobot 0.6's template; if it changes, our sections go last
LEROBOT_NO_EVAL_LINE = "_No evaluation results have been provided for this policy yet._"


def summarize_alignment(alignment, root: Path, config) -> dict:
    """Skill starts and durations per task, scored against the expert's true phases when the dataset has them
    (casil-collect writes them); saved with checkpoints (ALIGNMENT_SUMMARY_FILENAME) and shown on the card."""
    from lerobot_casil.alignment.scoring import boundary_statistics, read_expert_phases

    return {"aligner": config.aligner,
            "tasks": boundary_statistics(alignment, config.task_priors, read_expert_phases(root))}


def priors_section(task_priors: dict[str, list[str]]) -> list[str]:
    lines = ["### Tasks and cognition priors", "",
             "Each task's skills, in the order the policy runs them (one option each):", ""]
    for task, skills in task_priors.items():
        lines += [f"**{task}**", ""] + [f"{k + 1}. {s}" for k, s in enumerate(skills)] + [""]
    return lines


def alignment_section(summary: dict | None) -> list[str]:
    from lerobot_casil.alignment.scoring import boundary_markdown

    lines = ["### Skill alignment of the training demos", ""]
    if not summary:
        return lines + ["No alignment summary was saved with this checkpoint.", ""]
    lines += [f"Aligner: `{summary.get('aligner', '?')}` (how the unlabeled demos were split into the skills).", ""]
    return lines + boundary_markdown(summary.get("tasks", {}))


def evaluation_section(eval_infos: dict[str, dict] | None, repo_id: str | None) -> list[str]:
    lines = ["### Evaluation (lerobot-eval)", ""]
    if not eval_infos:
        target = repo_id or "<this checkpoint>"
        return lines + [
            "Not evaluated in this card yet. Evaluate with "
            f"`lerobot-eval --policy.path={target} --env.type=<env> --eval.n_episodes=50`, then rebuild the card "
            "with `casil-card <checkpoint folder> --eval-info <eval_info.json>`.",
            "",
        ]
    lines += ["| evaluation | episodes | success (%) | mean summed reward |", "|---|---|---|---|"]
    for name, info in eval_infos.items():
        o = info.get("overall", info)
        lines.append(f"| {name} | {o.get('n_episodes', '?')} | {o.get('pc_success', float('nan')):.1f} "
                     f"| {o.get('avg_sum_reward', float('nan')):.2f} |")
    return lines + [""]


def usage_section(config, repo_id: str | None, cfg=None) -> list[str]:
    target = repo_id or "<user>/<repo>"
    task = next(iter(config.task_priors), "<task>")
    first = (config.task_priors.get(task) or ["<skill>"])[-1]
    train = ""
    if cfg is not None:
        train = (f"lerobot-train --policy.type=casil --dataset.repo_id={cfg.dataset.repo_id} "
                 f"--steps={cfg.steps} --batch_size={cfg.batch_size} --seed={cfg.seed} "
                 f"--policy.aligner={config.aligner} --policy.history_length={config.history_length}")
    lines = ["### Reproduce and use", ""]
    if train:
        lines += ["Trained with (LeRobot + `pip install lerobot_policy_casil`):", "", "```bash", train, "```", ""]
    lines += [
        "Load and run; steer the skills by text or index (the low level still decides when each one ends):",
        "",
        "```python",
        "from lerobot.policies.factory import get_policy_class",
        "import lerobot_policy_casil  # registers the casil policy type",
        "",
        f'policy = get_policy_class("casil").from_pretrained("{target}")',
        "policy.reset()",
        f'policy.set_skill({first!r})          # switch now',
        "policy.set_skill_order([2, 0, 1])   # the next skills, in this order",
        "```",
        "",
        f"From the command line: `lerobot-eval --policy.path={target} --policy.skill_order='[2,0,1,3]' ...`.",
        "",
    ]
    return lines


def casil_sections(config, alignment_summary: dict | None, eval_infos: dict | None = None, cfg=None) -> str:
    repo_id = getattr(config, "repo_id", None)
    lines = ["## CasIL: skills from human cognition priors", "",
             "A two-level policy (Chen et al., AAAI 2024): a cognition generator picks the next skill from the "
             "task's ordered, human-written skill list; a skill-conditioned causal transformer acts until the "
             "skill ends.", ""]
    lines += priors_section(config.task_priors) + alignment_section(alignment_summary)
    lines += evaluation_section(eval_infos, repo_id) + usage_section(config, repo_id, cfg)
    return "\n".join(lines)


def validate_if_online(card: ModelCard) -> bool:
    """Run the Hub's card validation; when the Hub cannot be reached (offline), warn and return False."""
    try:
        card.validate()
        return True
    except ValueError:
        raise  # the Hub looked at the card and rejected it: a real error
    except Exception as e:  # noqa: BLE001  (offline mode, no network, timeouts: all mean "not checked")
        logger.warning(f"Model card not validated: the Hub's validation needs the network ({type(e).__name__}).")
        return False


def build_model_card(policy_config, dataset_repo_id: str, license: str | None, tags: list[str] | None,
                     cfg=None, dataset_meta=None, alignment_summary: dict | None = None,
                     eval_infos: dict | None = None) -> ModelCard:
    """LeRobot's model card (same metadata and template) with the CasIL sections appended."""
    from importlib.resources import files

    from lerobot.policies.pretrained import _build_card_context

    card_data = ModelCardData(
        license=license or "apache-2.0",
        library_name="lerobot",
        pipeline_tag="robotics",
        tags=sorted(set(tags or []).union({"robotics", "lerobot", "casil", "skill-imitation"})),
        model_name="casil",
        datasets=dataset_repo_id,
    )
    context = _build_card_context(cfg, dataset_meta, policy_config.input_features, policy_config.output_features)
    context["policy_repo_id"] = getattr(policy_config, "repo_id", None)
    context["base_model"] = None
    template = files("lerobot.templates").joinpath("lerobot_modelcard_template.md").read_text(encoding="utf-8")
    base = ModelCard.from_template(card_data, template_str=template, **context).content
    ours = casil_sections(policy_config, alignment_summary, eval_infos, cfg)
    if eval_infos:  # LeRobot's generic "no results" line would contradict our table
        base = base.replace(LEROBOT_NO_EVAL_LINE, "_See the lerobot-eval table in the CasIL section above._")
    # CasIL's sections go first, after LeRobot's one-paragraph summary: the skills are what this card is about.
    head, sep, tail = base.partition(LEROBOT_FIRST_SECTION)
    card = ModelCard(head.rstrip() + "\n\n" + ours + "\n\n" + sep + tail if sep else base.rstrip() + "\n\n" + ours)
    validate_if_online(card)
    return card
