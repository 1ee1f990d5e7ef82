"""Evaluation rollouts of a trained CasIL checkpoint that show and steer its skills.

    casil-rollout --policy.path outputs/train/casil/checkpoints/last/pretrained_model --env kitchen \\
        --episodes 10 --out outputs/rollouts/kitchen
    casil-rollout --policy.path ... --env kitchen --skill-order 2 0 1 3      # command an order (texts or indices)

For every episode it writes `episode_<i>.mp4` (unless `--no-video`): each frame carries the active skill's text
and a timeline bar of the skills so far (one colour per skill of the prior), and `episode_<i>_skills.json`:
the skill switches (step, `skill_index` in the prior, `chain_position` = how many skills ran before it, text),
how many of its skill choices took the prior's next slot (`next_slot_decisions` of `decisions`; also counted
over the choices made with every earlier skill's subtask done, `on_track_*`), success, subtasks completed and, for kitchen, the order in which the subtasks were actually completed. `summary.json` / `summary.md` give the success rate, the
mean subtasks completed and, with `--skill-order`, how often the completed subtasks followed the commanded
order. Evaluation seeds start at `--seed` (1000, as lerobot-eval). The policy's pre/post-processors come from
the checkpoint folder (lerobot-train saves them there).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

ENV_CONFIGS = {"kitchen": "casil_kitchen", "fetch": "casil_fetch", "maze": "casil_maze"}
# The i-th skill of each env's prior file is this subtask (kitchen is the only env whose subtasks can be done
# in any order; fetch and maze fix the order in the env itself).
KITCHEN_SKILL_SUBTASK = ["microwave", "kettle", "light switch", "slide cabinet"]
PALETTE = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189), (140, 86, 75),
           (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207)]


def overlay(frame: np.ndarray, text: str, positions: list[int], total_steps: int, num_skills: int) -> np.ndarray:
    """The frame with a caption (the active skill) on top and a timeline bar (one colour per skill) below."""
    from PIL import Image, ImageDraw, ImageFont

    h, w = frame.shape[:2]
    caption_h, bar_h = max(14, h // 12), max(6, h // 24)
    canvas = Image.new("RGB", (w, h + caption_h + bar_h), (0, 0, 0))
    canvas.paste(Image.fromarray(frame), (0, caption_h))
    draw = ImageDraw.Draw(canvas)
    size = max(8, caption_h - 4)
    font = ImageFont.load_default(size=size)
    while size > 8 and draw.textlength(text, font=font) > w - 6:  # shrink long skill texts to fit the width
        size -= 1
        font = ImageFont.load_default(size=size)
    colour = PALETTE[positions[-1] % len(PALETTE)] if positions else (255, 255, 255)
    draw.text((3, 1), text, fill=colour, font=font)
    y0 = h + caption_h
    for step, pos in enumerate(positions):  # one column per step, scaled to the episode's step limit
        x0, x1 = int(step * w / total_steps), int((step + 1) * w / total_steps)
        draw.rectangle([x0, y0, max(x0, x1 - 1), y0 + bar_h - 1], fill=PALETTE[pos % len(PALETTE)])
    return np.asarray(canvas)


def load_policy(path: Path):
    from lerobot.configs import PreTrainedConfig
    from lerobot.policies.factory import get_policy_class, make_pre_post_processors

    import lerobot_casil  # noqa: F401  (registers the policy types)

    config = PreTrainedConfig.from_pretrained(path)
    if config.type != "casil":
        raise SystemExit(f"casil-rollout: {path} holds a {config.type!r} policy; this command shows CasIL skills.")
    policy = get_policy_class("casil").from_pretrained(path)
    policy.config.device = "cpu"
    pre, post = make_pre_post_processors(policy.config, pretrained_path=str(path))
    return policy, pre, post


def run_episode(policy, pre, post, env, seed: int, skill_order: list[str], video: bool) -> tuple[dict, list]:
    from lerobot.envs.utils import preprocess_observation

    obs, info = env.reset(seed=seed)
    policy.reset()
    if skill_order:
        policy.set_skill_order(skill_order)
    task = env.task
    frames, positions, switches, last = [], [], [], None
    total_reward, terminated, truncated, step = 0.0, False, False, 0
    # Subtasks done so far (kitchen and maze; kitchen with a commanded order: only those done in that order).
    ordered = getattr(env, "order", None) is not None
    done = info.get("subtasks_in_order" if ordered else "subtasks_completed")
    prior = policy.config.task_priors[task]  # the policy looks its task up by this same string
    while not (terminated or truncated):
        batch = pre({**preprocess_observation({k: v[None] for k, v in obs.items()}), "task": [task]})
        action = post(policy.select_action(batch))
        skill = policy.current_skills()[0]
        index = prior.index(skill["text"])  # which skill of the prior (not how many skills ran before it)
        if (skill["position"], skill["option"]) != last:
            switches.append({"step": step, "skill_index": index, "chain_position": skill["position"],
                             "text": skill["text"], "subtasks_done": done})
            last = (skill["position"], skill["option"])
        positions.append(index)
        if video:
            frames.append(overlay(env.render(), skill["text"], positions, env._max_episode_steps, len(prior)))
        obs, reward, terminated, truncated, info = env.step(action.numpy()[0])
        total_reward += float(reward)
        done = info.get("subtasks_in_order" if ordered else "subtasks_completed")
        step += 1
    # A decision takes the prior's next slot when the k-th skill run is the prior's k-th (the chain so far is
    # what the generator reads); choices past the end of the prior are not counted.
    # "On track": every skill run before it did its subtask (k subtasks done at the k-th choice), so the prior's
    # next slot is also what the state asks for; elsewhere re-running an undone skill can be the sensible choice.
    decisions = [s for s in switches if s["chain_position"] < len(prior)]
    on_track = [s for s in decisions if s["subtasks_done"] is not None and s["subtasks_done"] == s["chain_position"]]
    record = {"seed": seed, "steps": step, "success": bool(info.get("is_success", False)),
              "subtasks_completed": info.get("subtasks_completed"), "sum_reward": total_reward,
              "skill_order": skill_order, "switches": switches, "decisions": len(decisions),
              "next_slot_decisions": sum(s["skill_index"] == s["chain_position"] for s in decisions),
              "on_track_decisions": len(on_track),
              "on_track_next_slot_decisions": sum(s["skill_index"] == s["chain_position"] for s in on_track)}
    if hasattr(env, "completed"):
        record["completed_subtasks"] = list(env.completed)
    return record, frames


def followed_order(record: dict, commanded: list[int]) -> int:
    """How many of the first commanded (kitchen) subtasks were completed first, in the commanded order."""
    done = record.get("completed_subtasks", [])
    wanted = [KITCHEN_SKILL_SUBTASK[k] for k in commanded]
    n = 0
    for got, want in zip(done, wanted, strict=False):
        if got != want:
            break
        n += 1
    return n
