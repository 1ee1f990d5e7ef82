"""Maze navigation with a chain of named rooms: the stand-in for the paper's point-goal quadruped navigation.

Plain point-goal navigation is one skill, so the task here is a tour: starting somewhere in the middle of
gymnasium-robotics' medium PointMaze, visit the north-west room, then the south-east room, then the north-east
room, then the south-west room, in that order. Each leg is one skill ("Go to the north-west room." ...).

- Each episode draws the start cell (one of the central cells) and, for every room, the landmark: one of the
  room's cells plus a uniform offset of up to `landmark_jitter` in x and y. A landmark counts as visited when
  the ball comes within `reach_radius` of it *while it is the next one in the chain*; passing through a room
  out of turn counts for nothing.
- Observations follow LeRobot's conventions: ``agent_pos`` (4) is the ball's position and velocity;
  ``environment_state`` (8) is the four landmark positions in visiting order; ``pixels`` (H, W, 3 uint8, the
  overhead camera) is added with ``obs_type="pixels_agent_pos"``. **Which landmarks have been visited is not
  observed**: a policy must remember its progress (that is what makes the task long-horizon; a memoryless
  policy cannot tell "going to the south-east room" from "coming back from it" in a shared corridor).
- The episode terminates with ``info["is_success"] = True`` when the last landmark is reached; otherwise it is
  truncated after `max_episode_steps`. ``info["subtasks_completed"]`` counts the landmarks visited so far
  (partial credit); the reward is 1 for each landmark newly visited, so an episode's summed reward (which
  `lerobot-eval` reports) is the same count.
- One env step applies the action for `action_repeat` (default 2) simulator steps of PointMaze (10 ms each),
  so the env runs at 50 Hz and a tour takes about 300 steps.
- Perturbations for evaluation: Gaussian action noise (`action_noise`) and random pushes (`push_prob`: per
  step, the commanded force is replaced by a random full-strength one).
"""

from __future__ import annotations

import numpy as np

from lerobot_casil.bench.envs.base import BenchmarkEnv

MAZE_TASK = "Visit the north-west, south-east, north-east and south-west rooms in that order."
MAZE_PRIORS = [
    "Go to the north-west room.",
    "Go to the south-east room.",
    "Go to the north-east room.",
    "Go to the south-west room.",
]
# gymnasium-robotics' MEDIUM_MAZE (1 = wall), rows top (north) to bottom (south).
MAZE_MAP = [
    [1, 1, 1, 1, 1, 1, 1, 1],
    [1, 0, 0, 1, 1, 0, 0, 1],
    [1, 0, 0, 1, 0, 0, 0, 1],
    [1, 1, 0, 0, 0, 1, 1, 1],
    [1, 0, 0, 1, 0, 0, 0, 1],
    [1, 0, 1, 0, 0, 1, 0, 1],
    [1, 0, 0, 0, 1, 0, 0, 1],
    [1, 1, 1, 1, 1, 1, 1, 1],
]
# (row, col) cells of each room, in visiting order, and the central cells a tour may start from.
ROOMS = [
    [(1, 1), (1, 2), (2, 1), (2, 2)],  # north-west
    [(5, 6), (6, 5), (6, 6), (4, 6)],  # south-east
    [(1, 5), (1, 6), (2, 5), (2, 6)],  # north-east
    [(4, 1), (5, 1), (6, 1), (4, 2)],  # south-west
]
START_CELLS = [(3, 3), (3, 4), (4, 4), (5, 3), (5, 4), (2, 4)]


def cell_to_xy(cell: tuple[int, int]) -> np.ndarray:
    """Centre of a (row, col) cell in world coordinates (cell size 1, maze centred at the origin)."""
    rows, cols = len(MAZE_MAP), len(MAZE_MAP[0])
    return np.array([cell[1] + 0.5 - cols / 2, rows / 2 - cell[0] - 0.5])


def xy_to_cell(xy: np.ndarray) -> tuple[int, int]:
    rows, cols = len(MAZE_MAP), len(MAZE_MAP[0])
    return int(np.floor(rows / 2 - xy[1])), int(np.floor(xy[0] + cols / 2))


class MazeTourEnv(BenchmarkEnv):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 50}

    def __init__(
        self,
        obs_type: str = "state",
        image_size: int = 96,
        render_mode: str | None = "rgb_array",
        max_episode_steps: int = 500,
        action_repeat: int = 2,
        reach_radius: float = 0.45,
        landmark_jitter: float = 0.25,
        action_noise: float = 0.0,
        push_prob: float = 0.0,
    ):
        super().__init__(MAZE_TASK, obs_type, image_size, render_mode, max_episode_steps, action_noise, push_prob)
        from gymnasium_robotics.envs.maze.point_maze import PointMazeEnv

        if action_repeat < 1:
            raise ValueError(f"action_repeat must be >= 1, got {action_repeat}")
        self.action_repeat = action_repeat
        self.reach_radius = reach_radius
        self.landmark_jitter = landmark_jitter
        self._env = PointMazeEnv(
            maze_map=MAZE_MAP,
            render_mode="rgb_array",
            continuing_task=True,
            width=image_size,
            height=image_size,
        )
        n = len(ROOMS)
        self._init_spaces(state_dim=4, env_dim=2 * n, action_dim=2)
        self.landmarks = np.zeros((n, 2))
        self.visited = 0
        self.raw_obs: dict | None = None  # what the scripted expert reads (includes the progress)

    def _obs(self, raw: dict) -> dict:
        ball = raw["observation"]
        self.raw_obs = {
            "position": ball[:2].copy(),
            "velocity": ball[2:4].copy(),
            "target": self.landmarks[min(self.visited, len(ROOMS) - 1)].copy(),
            "leg": self.visited,
        }
        return self._observation(ball, self.landmarks.reshape(-1))

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        start = START_CELLS[self._rng.integers(len(START_CELLS))]
        for k, room in enumerate(ROOMS):
            cell = room[self._rng.integers(len(room))]
            offset = self._rng.uniform(-self.landmark_jitter, self.landmark_jitter, 2)
            self.landmarks[k] = cell_to_xy(cell) + offset
        final = np.array(xy_to_cell(self.landmarks[-1]))
        raw, _ = self._env.reset(
            seed=None if seed is None else int(seed), options={"reset_cell": np.array(start), "goal_cell": final}
        )
        self.visited = 0
        self._steps = 0
        return self._obs(raw), {"is_success": False, "subtasks_completed": 0}

    def step(self, action):
        action = self.perturb(action, pushed_dims=2)
        n = len(ROOMS)
        visited_before = self.visited
        for _ in range(self.action_repeat):
            raw, *_ = self._env.step(action)
            next_landmark = self.landmarks[min(self.visited, n - 1)]
            if self.visited < n and np.linalg.norm(raw["observation"][:2] - next_landmark) <= self.reach_radius:
                self.visited += 1
            if self.visited == n:
                break  # the tour is over (also when stepped again after it ended)
        self._steps += 1
        success = self.visited == len(ROOMS)
        truncated = (not success) and self._steps >= self._max_episode_steps
        info = {"is_success": success, "subtasks_completed": self.visited}
        # Reward: landmarks newly visited this step, so an episode's summed reward is its partial credit.
        return self._obs(raw), float(self.visited - visited_before), success, truncated, info
