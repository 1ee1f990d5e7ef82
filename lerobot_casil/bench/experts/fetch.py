"""Scripted Fetch pick-and-place expert: proportional Cartesian control through four phases.

Phase 0 reach above the block, 1 descend and close the gripper, 2 carry to the target, 3 hold. The expert
reads the wrapped env's raw observation (`env.raw_obs`) and reports its phase for every action it returns.
"""

from __future__ import annotations

import numpy as np


class FetchExpert:
    num_phases = 4

    def __init__(self, gain: float = 10.0, action_noise: float = 0.0, seed: int | None = None):
        self.gain = gain
        self.action_noise = action_noise
        self.rng = np.random.default_rng(seed)
        self.reset()

    def reset(self):
        self.phase = 0
        self._grip_steps = 0

    def act(self, raw_obs: dict) -> tuple[np.ndarray, int]:
        o = raw_obs["observation"]
        grip, obj, goal = o[0:3], o[3:6], raw_obs["desired_goal"]
        width = o[9] + o[10]
        above = obj + np.array([0.0, 0.0, 0.06])
        if self.phase == 0 and np.linalg.norm(above - grip) < 0.015:
            self.phase = 1
        if self.phase == 1 and np.linalg.norm(obj - grip) < 0.01:
            self._grip_steps += 1
            if self._grip_steps >= 3 and width < 0.055:
                self.phase = 2
        if self.phase == 2 and np.linalg.norm(goal - obj) < 0.02:
            self.phase = 3
        action = np.zeros(4)
        if self.phase == 0:
            action[:3], action[3] = self.gain * (above - grip), 1.0
        elif self.phase == 1:
            closing = np.linalg.norm(obj - grip) < 0.01
            action[:3], action[3] = self.gain * (obj - grip), -1.0 if closing else 1.0
        elif self.phase == 2:
            action[:3], action[3] = self.gain * (goal - obj), -1.0
        else:
            action[:3], action[3] = self.gain * (goal - obj) * 0.5, -1.0
        if self.action_noise > 0:
            action[:3] += self.rng.normal(0, self.action_noise, 3)
        return np.clip(action, -1.0, 1.0).astype(np.float32), self.phase
