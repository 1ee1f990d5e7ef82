"""Small kinematic manipulation tasks with scripted experts, for the skill-finding suite.

A point gripper in 3-D (25 Hz) is driven by velocity commands through a first-order lag, with a gripper that
opens and closes at a finite rate and can hold a block. The robot's own state is what a real arm logs:
``observation.state`` = gripper position (3), finger width (1), gripper velocity (3). Object and target
positions are drawn per episode and, for most tasks, *not* recorded (``env_state=False``), so an aligner sees
only the robot, as in most real LeRobot datasets. Each expert is a chain of proportional controllers, one per
skill, that hands over on a condition of the (hidden) scene; it reports which skill every frame belongs to.

The tasks differ in what changes at a skill boundary: the target of the motion (`reach`), only the speed
along the same direction (`speed`, `approach`), the gripper (`pick`, `pick_place`), a pause (`pause`), and
which object moves (`push`, with the block's state recorded).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

DT = 0.04  # seconds per frame (25 fps)
FPS = 25
MAX_SPEED = 0.5  # m/s at a full velocity command
LAG = 0.3  # fraction of the gap between command and velocity closed per frame
GRIP_RATE = 0.01  # metres of finger width per frame
OPEN, CLOSED = 0.08, 0.0
ROBOT_STATE_DIM, ENV_STATE_DIM, ACTION_DIM = 7, 6, 4  # `Scene.robot_state`, `Scene.env_state`, the command
BLOCK_WIDTH = 0.04


@dataclass
class Scene:
    pos: np.ndarray  # gripper position
    vel: np.ndarray
    width: float  # finger width
    block: np.ndarray
    target: np.ndarray
    waypoints: np.ndarray  # (n, 3) hidden places to visit
    holding: bool = False

    def robot_state(self) -> np.ndarray:
        return np.concatenate([self.pos, [self.width], self.vel]).astype(np.float32)

    def env_state(self) -> np.ndarray:
        return np.concatenate([self.block, self.target]).astype(np.float32)


def random_scene(rng: np.random.Generator, num_waypoints: int) -> Scene:
    pos = rng.uniform([-0.1, -0.1, 0.15], [0.1, 0.1, 0.25])
    block = np.r_[rng.uniform(-0.25, 0.25, 2), 0.02]
    target = np.r_[rng.uniform(-0.25, 0.25, 2), 0.02]
    while np.linalg.norm(target[:2] - block[:2]) < 0.12:
        target = np.r_[rng.uniform(-0.25, 0.25, 2), 0.02]
    waypoints = [pos]
    for _ in range(num_waypoints):  # each at least 10 cm from the one before, so every reach is a real motion
        w = rng.uniform([-0.3, -0.3, 0.05], [0.3, 0.3, 0.35])
        while np.linalg.norm(w - waypoints[-1]) < 0.1:
            w = rng.uniform([-0.3, -0.3, 0.05], [0.3, 0.3, 0.35])
        waypoints.append(w)
    return Scene(pos=pos, vel=np.zeros(3), width=OPEN, block=block, target=target, waypoints=np.array(waypoints[1:]))


def step(scene: Scene, action: np.ndarray) -> None:
    """Advance the scene by one frame under `action` = (velocity command xyz in [-1, 1], gripper: <0 close)."""
    command = np.clip(action[:3], -1, 1) * MAX_SPEED
    scene.vel = scene.vel + LAG * (command - scene.vel)
    scene.pos = scene.pos + scene.vel * DT
    closing = action[3] < 0
    floor = BLOCK_WIDTH if (closing and np.linalg.norm(scene.pos - scene.block) < 0.02) else CLOSED
    goal_width = floor if closing else OPEN
    scene.width = float(np.clip(goal_width, scene.width - GRIP_RATE, scene.width + GRIP_RATE))
    scene.holding = closing and scene.width <= BLOCK_WIDTH + 1e-6 and np.linalg.norm(scene.pos - scene.block) < 0.02
    if scene.holding:
        scene.block = scene.pos.copy()
    elif scene.block[2] > 0.02:  # dropped: falls back to the table
        scene.block[2] = 0.02


def toward(scene: Scene, goal: np.ndarray, gain: float = 6.0, speed: float = 1.0) -> np.ndarray:
    """A velocity command towards `goal`, saturating at `speed` (fraction of MAX_SPEED)."""
    v = gain * (goal - scene.pos)
    n = np.linalg.norm(v)
    return v * (speed / n) if n > speed else v


class Expert:
    """A chain of skills: `skill(k, scene)` gives the action; `done(k, scene, frames_in_skill)` hands over."""

    num_skills: int
    num_waypoints = 0
    priors: list[str]
    task: str

    def __init__(self, rng: np.random.Generator):
        self.rng = rng

    def begin(self, scene: Scene) -> None:
        """Per-episode draws (speeds, pause lengths)."""

    def skill(self, k: int, scene: Scene) -> np.ndarray:
        raise NotImplementedError

    def done(self, k: int, scene: Scene, frames: int) -> bool:
        raise NotImplementedError

    def after_step(self, scene: Scene) -> None:
        """Scene physics particular to the task, after each step (e.g. contact)."""


class Reach(Expert):
    def __init__(self, rng, num_waypoints: int):
        super().__init__(rng)
        self.num_skills = self.num_waypoints = num_waypoints
        ordinals = ["first", "second", "third", "fourth", "fifth", "sixth"]
        self.priors = [f"Move the gripper to the {ordinals[k]} marker." for k in range(num_waypoints)]
        self.task = f"Touch the {num_waypoints} markers in turn."

    def skill(self, k, scene):
        return np.r_[toward(scene, scene.waypoints[k]), 1.0]

    def done(self, k, scene, frames):
        return np.linalg.norm(scene.waypoints[k] - scene.pos) < 0.015


class Speed(Expert):
    """Three moves along +x, slow - fast - slow: the skills differ only in speed."""

    num_skills = 3
    priors = ["Creep forward slowly.", "Move forward quickly.", "Creep forward slowly again."]
    task = "Advance along the rail: slow, fast, then slow."

    def begin(self, scene):
        self.speeds = [self.rng.uniform(0.2, 0.3), self.rng.uniform(0.8, 1.0), self.rng.uniform(0.2, 0.3)]
        self.lengths = self.rng.integers(15, 30, 3)

    def skill(self, k, scene):
        return np.r_[self.speeds[k], 0.0, 0.0, 1.0]

    def done(self, k, scene, frames):
        return frames >= self.lengths[k]


class Approach(Expert):
    """Fast towards the block, slowly the last few centimetres along the same line, then close the gripper."""

    num_skills = 3
    priors = ["Move quickly towards the block.", "Slowly close in on the block.", "Close the gripper on the block."]
    task = "Grasp the block carefully."

    def begin(self, scene):
        self.slow_from = self.rng.uniform(0.08, 0.12)
        scene.pos = scene.block + np.r_[self.rng.uniform(-0.4, 0.4, 2), self.rng.uniform(0.15, 0.3)]

    def skill(self, k, scene):
        if k == 0:
            return np.r_[toward(scene, scene.block, gain=20.0, speed=0.8), 1.0]
        if k == 1:
            return np.r_[toward(scene, scene.block, gain=20.0, speed=0.15), 1.0]
        return np.r_[toward(scene, scene.block, gain=3.0, speed=0.05), -1.0]

    def done(self, k, scene, frames):
        d = np.linalg.norm(scene.block - scene.pos)
        if k == 0:
            return d < self.slow_from
        if k == 1:
            return d < 0.01
        return scene.holding and frames >= 8


class Pick(Expert):
    num_skills = 3
    priors = ["Move the gripper above the block.", "Lower the gripper and grasp the block.", "Lift the block up."]
    task = "Pick up the block."

    def skill(self, k, scene):
        above = scene.block + np.array([0, 0, 0.08])
        if k == 0:
            return np.r_[toward(scene, above), 1.0]
        if k == 1:
            near = np.linalg.norm(scene.block - scene.pos) < 0.01
            return np.r_[toward(scene, scene.block, speed=0.5), -1.0 if near else 1.0]
        return np.r_[toward(scene, scene.block * [1, 1, 0] + [0, 0, self.lift_to]), -1.0]

    def begin(self, scene):
        self.lift_to = self.rng.uniform(0.15, 0.25)

    def done(self, k, scene, frames):
        if k == 0:
            return np.linalg.norm(scene.block + [0, 0, 0.08] - scene.pos) < 0.015
        if k == 1:
            return scene.holding and frames >= 3
        return scene.pos[2] > self.lift_to - 0.01


class PickPlace(Pick):
    num_skills = 5
    priors = [
        "Move the gripper above the block.",
        "Lower the gripper and grasp the block.",
        "Lift the block up.",
        "Carry the block over the target.",
        "Put the block down and let go.",
    ]
    task = "Put the block on the target."

    def skill(self, k, scene):
        if k < 3:
            return super().skill(k, scene)
        over = scene.target * [1, 1, 0] + [0, 0, self.lift_to]
        if k == 3:
            return np.r_[toward(scene, over), -1.0]
        low = np.linalg.norm(scene.pos - scene.target) < 0.015
        return np.r_[toward(scene, scene.target, speed=0.5), 1.0 if low else -1.0]

    def done(self, k, scene, frames):
        if k < 3:
            return super().done(k, scene, frames)
        if k == 3:
            return np.linalg.norm(scene.target * [1, 1, 0] + [0, 0, self.lift_to] - scene.pos) < 0.015
        return scene.width >= OPEN - 1e-6 and frames > 3


class Pause(Expert):
    """Go to a place, wait there, come back: the middle skill is a pause."""

    num_skills = 3
    num_waypoints = 1
    priors = ["Move the gripper to the marker.", "Wait at the marker.", "Return the gripper to where it started."]
    task = "Visit the marker, wait, and come back."

    def begin(self, scene):
        self.home = scene.pos.copy()
        self.wait = self.rng.integers(10, 25)

    def skill(self, k, scene):
        if k == 0:
            return np.r_[toward(scene, scene.waypoints[0]), 1.0]
        if k == 1:
            return np.r_[toward(scene, scene.waypoints[0], gain=1.0, speed=0.02), 1.0]
        return np.r_[toward(scene, self.home), 1.0]

    def done(self, k, scene, frames):
        if k == 0:
            return np.linalg.norm(scene.waypoints[0] - scene.pos) < 0.015
        if k == 1:
            return frames >= self.wait
        return np.linalg.norm(self.home - scene.pos) < 0.015


class Push(Expert):
    """Move behind the block (seen from the target), then push it to the target: the block moves in skill 2."""

    num_skills = 2
    priors = ["Move the gripper behind the block.", "Push the block to the target."]
    task = "Push the block onto the target."

    def _behind(self, scene):
        d = scene.target - scene.block
        d[2] = 0
        return scene.block - 0.04 * d / np.linalg.norm(d)

    def begin(self, scene):
        scene.pos[2] = self.rng.uniform(0.08, 0.12)

    def skill(self, k, scene):
        if k == 0:  # over the block's height until close above the pushing spot, so as not to touch it
            behind = self._behind(scene)
            behind[2] += min(0.08, 2.0 * np.linalg.norm(behind[:2] - scene.pos[:2]))
            return np.r_[toward(scene, behind), 1.0]
        d = scene.target - scene.block
        d[2] = 0
        remaining = np.linalg.norm(d)
        d /= remaining + 1e-9
        aim = scene.block - 0.03 * d  # inside the contact radius, behind the block as seen from the target
        push = min(0.3, 3.0 * remaining) * d + 5.0 * (aim - scene.pos)
        return np.r_[push, 1.0]

    def done(self, k, scene, frames):
        if k == 0:
            return np.linalg.norm(self._behind(scene) - scene.pos) < 0.01
        return np.linalg.norm(scene.block[:2] - scene.target[:2]) < 0.015

    def after_step(self, scene):
        push_contact(scene)


def push_contact(scene: Scene) -> None:
    """A pusher in contact with the block (within 3.5 cm, at its height) drags it along with its own motion:
    a simple stand-in for pushing that keeps the block in front of the pusher."""
    gap = scene.block[:2] - scene.pos[:2]
    if np.linalg.norm(gap) < 0.035 and abs(scene.pos[2] - scene.block[2]) < 0.02 and not scene.holding:
        scene.block[:2] = scene.block[:2] + scene.vel[:2] * DT


EXPERTS = {
    "reach3": lambda rng: Reach(rng, 3),
    "reach5": lambda rng: Reach(rng, 5),
    "speed": Speed,
    "approach": Approach,
    "pick": Pick,
    "pick_place": PickPlace,
    "pause": Pause,
    "push": Push,
}


def rollout(name: str, seed: int, env_state: bool, action_noise: float = 0.05, max_frames: int = 400):
    """One expert episode of task `name`: (frames [{feature: value}], phases), or None if it did not finish."""
    rng = np.random.default_rng(seed)
    expert = EXPERTS[name](rng)
    scene = random_scene(rng, max(expert.num_waypoints, 1))
    expert.begin(scene)
    frames, phases = [], []
    k, in_skill = 0, 0
    for _ in range(max_frames):
        action = expert.skill(k, scene).astype(np.float64)
        action[:3] = np.clip(action[:3] + rng.normal(0, action_noise, 3), -1, 1)
        frame = {"observation.state": scene.robot_state(), "action": action.astype(np.float32)}
        if env_state:
            frame["observation.environment_state"] = scene.env_state()
        frames.append(frame)
        phases.append(k)
        step(scene, action)
        expert.after_step(scene)
        in_skill += 1
        if expert.done(k, scene, in_skill):
            k, in_skill = k + 1, 0
            if k == expert.num_skills:
                return frames, phases
    return None


def task_info(name: str) -> tuple[str, list[str]]:
    expert = EXPERTS[name](np.random.default_rng(0))
    return expert.task, list(expert.priors)
