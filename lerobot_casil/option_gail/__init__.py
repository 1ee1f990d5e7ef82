"""Option-GAIL (Jing et al., ICML 2021), the paper's strongest baseline: H-BC's hierarchical policy improved online
by adversarial imitation.

    demos (s, a) ──EM: Viterbi options under the current policy──► (s, a, c_prev, c)   ─┐
    policy rollouts in the env ──────────────────────────────────► (s, a, c_prev, c)   ─┴─► discriminator D
    reward r = -log sigmoid(D(s, a, c_prev, c))   (high where D takes a step for a demo's; the env's reward unused)
    hierarchical PPO on r: option level p(c | s, c_prev) and action level pi(a | s, c), critic V(s, c)

Modules, one per box: `discriminator`, `options` (the EM step: demo options), `hierarchy` (H-BC's two levels
as distributions), `rollouts` (sampling through LeRobot's env and processors), `ppo`, `trainer` (the loop,
checkpoints, resume). The policy stays an `hbc` checkpoint, so `lerobot-eval --policy.path` scores it.
"""
