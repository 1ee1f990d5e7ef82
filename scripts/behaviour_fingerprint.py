"""Behaviour fingerprint for refactors: run it on two commits and compare the JSON files byte for byte.

    .venv/bin/python scripts/behaviour_fingerprint.py DATA_DIR OUT.json

It uses only interfaces that do not depend on the package layout: `casil-collect` (6 fetch demos into DATA_DIR,
once), the policy types by name through LeRobot's factory (CasIL, CasIL w/o Cognition, BC, H-BC), 12 seeded
in-process training steps each, then `select_action` step by step over the recorded observations of episode 0.
OUT.json holds every training loss and every action.
"""
import json, os, subprocess, sys
from pathlib import Path
os.environ.setdefault("HF_HUB_OFFLINE", "1"); os.environ.setdefault("MUJOCO_GL", "egl")
import torch, numpy as np
root = Path(sys.argv[1]); out = Path(sys.argv[2])
if not (root / "meta" / "info.json").is_file():
    subprocess.run([str(Path(sys.executable).parent / "casil-collect"), "--env", "fetch", "--num-episodes", "6",
                    "--root", str(root), "--seed", "0"], check=True)
os.environ["CASIL_CACHE_DIR"] = str(out.parent / f"cache_{out.stem}")
import lerobot_policy_casil  # noqa
from lerobot.configs import PreTrainedConfig
from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata, LeRobotDataset
from lerobot.datasets.factory import resolve_delta_timestamps
from lerobot.policies.factory import make_policy, make_pre_post_processors
result = {}
for ptype, extra in [("casil", {"text_encoder": "hashing"}), ("casil", {"text_encoder": "hashing", "cognition_weight": 0.0}), ("bc", {}), ("hbc", {})]:
    meta = LeRobotDatasetMetadata("local/casil_fetch", root=root)
    torch.manual_seed(0)
    policy = make_policy(PreTrainedConfig.get_choice_class(ptype)(device="cpu", push_to_hub=False, **extra), ds_meta=meta)
    ds = LeRobotDataset("local/casil_fetch", root=root, delta_timestamps=resolve_delta_timestamps(policy.config, meta))
    pre, post = make_pre_post_processors(policy.config, dataset_stats=meta.stats)
    gen = torch.Generator().manual_seed(0)
    loader = torch.utils.data.DataLoader(ds, batch_size=16, shuffle=True, generator=gen, drop_last=True)
    opt = torch.optim.Adam(policy.parameters(), lr=1e-3)
    policy.train(); losses = []
    it = iter(loader)
    for step in range(12):
        try: batch = next(it)
        except StopIteration: it = iter(loader); batch = next(it)
        loss, _ = policy.forward(pre(batch)); opt.zero_grad(); loss.backward(); opt.step(); losses.append(loss.item())
    policy.eval(); policy.reset()
    plain = LeRobotDataset("local/casil_fetch", root=root)
    actions = []
    ep0 = [i for i in range(len(plain)) if int(plain[i]["episode_index"]) == 0]
    for i in ep0:
        fr = plain[i]
        b = {k: v[None] for k, v in fr.items() if k.startswith("observation.")}
        b["task"] = [fr["task"]]
        actions.append(post(policy.select_action(pre(b))).numpy()[0].tolist())
    result[f"{ptype}{'_wo' if extra.get('cognition_weight') == 0.0 else ''}"] = {"losses": losses, "actions": actions}
out.write_text(json.dumps(result))
print("wrote", out, {k: v["losses"][-1] for k, v in result.items()})
