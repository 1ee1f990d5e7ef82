"""The benchmark harness: the envs and their scripted experts, demo collection, rollouts, and the helpers the
benchmark scripts under `benchmarks/` share. The method (`lerobot_casil.policies`, `.alignment`) never imports it."""
