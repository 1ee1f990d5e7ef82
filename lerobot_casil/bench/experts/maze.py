"""Scripted maze expert: breadth-first search over the maze cells to the next landmark, then PD control.

The expert steers the ball towards the centre of the next cell on the shortest cell path (or, in the
landmark's own cell, to the landmark itself) with a PD law, force = kp * (waypoint - position) - kd * velocity.
Its phase is the leg it is on (which landmark it is heading for), read from the env's `raw_obs`.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from lerobot_casil.bench.envs.maze import MAZE_MAP, cell_to_xy, xy_to_cell


def shortest_cell_path(start: tuple[int, int], goal: tuple[int, int]) -> list[tuple[int, int]]:
    """Cells from `start` to `goal` (both included) through free cells, 4-connected; [] if unreachable."""
    parent = {start: None}
    queue = deque([start])
    while queue:
        cell = queue.popleft()
        if cell == goal:
            break
        r, c = cell
        for nxt in ((r - 1, c), (r + 1, c), (r, c - 1), (r, c + 1)):
            if MAZE_MAP[nxt[0]][nxt[1]] == 0 and nxt not in parent:
                parent[nxt] = cell
                queue.append(nxt)
    if goal not in parent:
        return []
    path, cell = [], goal
    while cell is not None:
        path.append(cell)
        cell = parent[cell]
    return path[::-1]


class MazeExpert:
    num_phases = 4

    def __init__(self, kp: float = 10.0, kd: float = 1.0, action_noise: float = 0.0, seed: int | None = None):
        self.kp, self.kd = kp, kd
        self.action_noise = action_noise
        self.rng = np.random.default_rng(seed)

    def reset(self):
        pass

    def act(self, raw_obs: dict) -> tuple[np.ndarray, int]:
        pos, vel, target = raw_obs["position"], raw_obs["velocity"], raw_obs["target"]
        path = shortest_cell_path(xy_to_cell(pos), xy_to_cell(target))
        waypoint = target if len(path) <= 1 else cell_to_xy(path[1])
        action = self.kp * (waypoint - pos) - self.kd * vel
        if self.action_noise > 0:
            action = action + self.rng.normal(0, self.action_noise, 2)
        return np.clip(action, -1.0, 1.0).astype(np.float32), int(raw_obs["leg"])
