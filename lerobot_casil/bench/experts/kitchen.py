"""Scripted Franka-kitchen expert: differential inverse kinematics through per-subtask waypoints.

Each subtask is a short list of segments (move above/in front of a handle, approach, close the gripper, pull or
push along the motion the object allows, retreat). A segment gives an end-effector target (position and
orientation) that is re-computed every step from the simulator state, and a test that ends it. The action
is the damped least-squares joint step J^+ dx towards the target (7 arm joints; joints that would cross a
limit are dropped and the step re-solved), scaled to the env's joint-velocity action. The env's actions are
position-servo targets relative to the current joints and the arm moves about half the commanded amount per
step, so the command is doubled. Joint-space segments move the arm back to its start pose between subtasks,
which keeps later targets reachable.

The expert reads the simulator (`env.raw_obs["model"]`, `["data"]`) and reports its phase: the position, in
its `order`, of the subtask it is working on. Subtasks are numbered 0 microwave, 1 kettle, 2 light switch,
3 slide cabinet; the default order is 0 1 2 3 (the task's prior order), and with another order phase 0 is
the first subtask done.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

ACTION_PER_RAD = 1.0 / 0.16  # the env maps action 1.0 to a 0.16 rad joint-target step (2 rad/s x 80 ms)
SERVO_GAIN = 2.0  # the position servo reaches about half of the commanded step
OPEN, CLOSED = 1.0, -1.0
MICROWAVE_HINGE = np.array([-1.128, 0.455, 1.792])
MICROWAVE_QPOS, SLIDE_QPOS, LIGHT_QPOS = 22, 19, 17
KETTLE_X, KETTLE_Y, KETTLE_QW, KETTLE_QZ = 23, 24, 26, 29  # the kettle's free joint in qpos
KETTLE_YAW_GOAL = 2.0 * np.arctan2(-0.06, 0.99)  # the env's goal quaternion (w 0.99, z -0.06)
KETTLE_YAW_GAIN = 0.3  # m of contact offset per rad of yaw error
# The kettle push also ends once the kettle is on the burner (the env's own test) and has stopped moving back:
# less than KETTLE_STALL_PROGRESS m over the last KETTLE_STALL_STEPS steps (a push moves it about 15 mm a step;
# one against the burner's rim, under 1 mm).
KETTLE_STALL_STEPS, KETTLE_STALL_PROGRESS = 3, 0.003


def _kettle_on_burner(qpos: np.ndarray) -> bool:
    """FrankaKitchen's completion test for the kettle: its pose within the env's threshold of the goal pose."""
    from gymnasium_robotics.envs.franka_kitchen.kitchen_env import BONUS_THRESH, OBS_ELEMENT_GOALS, OBS_ELEMENT_INDICES

    pose = qpos[OBS_ELEMENT_INDICES["kettle"]]
    return float(np.linalg.norm(pose - OBS_ELEMENT_GOALS["kettle"])) < BONUS_THRESH


def _rot_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _rot_y(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rotation_error(target: np.ndarray, current: np.ndarray) -> np.ndarray:
    """Axis-angle vector of the rotation taking `current` to `target` (both 3x3)."""
    import mujoco

    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, (target @ current.T).reshape(-1))
    if quat[0] < 0:
        quat = -quat
    vel = np.zeros(3)
    mujoco.mju_quat2Vel(vel, quat, 1.0)
    return vel


@dataclass
class Segment:
    """One piece of a subtask: where the end effector goes, how the gripper is set, when it is done."""

    target: Callable[[], tuple[np.ndarray, np.ndarray]] | None  # () -> (position, rotation); None: joint move
    grip: float
    done: Callable[[], bool]
    max_steps: int
    speed: float = 0.05  # largest end-effector step per env step (m)


class KitchenExpert:
    num_phases = 4

    def __init__(self, action_noise: float = 0.0, seed: int | None = None, order: list[int] | None = None):
        order = list(range(self.num_phases)) if order is None else [int(i) for i in order]
        if sorted(order) != list(range(self.num_phases)):
            raise ValueError(f"order must list each of the subtasks 0..{self.num_phases - 1} once, got {order}")
        self.order = order
        self.action_noise = action_noise
        self.rng = np.random.default_rng(seed)
        self.reset()

    def reset(self):
        self._model = None
        self._plan: list[tuple[int, Segment]] = []
        self._index = 0
        self._steps_in_segment = 0

    # ------------------------------------------------------------------ simulator access
    def _bind(self, model, data) -> None:
        import mujoco

        self._model, self._data = model, data
        self._mj = mujoco
        self._ee = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "end_effector")
        self._lo = model.jnt_range[:7, 0]
        self._hi = model.jnt_range[:7, 1]
        self._home = data.qpos[:7].copy()
        self._rot0 = data.site_xmat[self._ee].reshape(3, 3).copy()
        self._plan = self._make_plan()

    def _site(self, name: str) -> np.ndarray:
        sid = self._mj.mj_name2id(self._model, self._mj.mjtObj.mjOBJ_SITE, name)
        return self._data.site_xpos[sid].copy()

    def _ee_pos(self) -> np.ndarray:
        return self._data.site_xpos[self._ee].copy()

    def _reach(self, point, grip: float, tol: float, max_steps: int, speed: float = 0.05, rotation=None) -> Segment:
        """Move the end effector to a fixed `point`; done within `tol` of it."""
        point = np.asarray(point, dtype=float)
        rotation = self._rot0 if rotation is None else rotation
        return Segment(lambda: (point, rotation), grip, lambda: np.linalg.norm(self._ee_pos() - point) < tol,
                       max_steps, speed)

    def _push(self, point, grip: float, done: Callable[[], bool], max_steps: int, speed: float,
              rotation=None) -> Segment:
        """Drive the end effector towards a fixed `point` (through an object) until `done`."""
        point = np.asarray(point, dtype=float)
        rotation = self._rot0 if rotation is None else rotation
        return Segment(lambda: (point, rotation), grip, done, max_steps, speed)

    def _retreat(self, offset, grip: float, max_steps: int, rotation=None) -> Segment:
        """Back away by `offset` from wherever the end effector is."""
        rotation = self._rot0 if rotation is None else rotation
        return Segment(lambda: (self._ee_pos() + offset, rotation), grip, lambda: False, max_steps)

    # ------------------------------------------------------------------ the plan
    def _make_plan(self) -> list[tuple[int, Segment]]:
        """The segments of every subtask, in `self.order`, each tagged with its position in that order.

        The demos' order (0 1 2 3) is the plan as first written: a joint-space homing move opens the kettle and
        light-switch subtasks. Any other order opens every subtask but the first with such a move, so each
        subtask starts from about the same arm pose whatever was done before it (a subtask's targets are read
        from the simulator when the episode starts; the objects they belong to do not move before then)."""
        blocks = [self._microwave(), self._kettle(), self._light_switch(), self._slide_cabinet()]
        canonical = list(self.order) == list(range(self.num_phases))
        plan: list[tuple[int, Segment]] = []
        for position, subtask in enumerate(self.order):
            segments = blocks[subtask]
            if not canonical and position > 0 and segments[0].target is not None:
                segments = [Segment(None, segments[0].grip, self._home_reached(0.1), 25), *segments]
            plan += [(position, seg) for seg in segments]
        return plan

    def _microwave(self) -> list[Segment]:
        """Grasp the vertical handle, pull it round the hinge while turning the gripper with the door."""
        q, r0 = self._data.qpos, self._rot0
        never = lambda: False  # noqa: E731  (a segment that only ends by its step budget)
        handle0 = self._site("microhandle_site")
        radius = handle0 - MICROWAVE_HINGE

        def on_arc(lead: float):
            angle = q[MICROWAVE_QPOS] - lead
            return MICROWAVE_HINGE + _rot_z(angle) @ radius + np.array([0.0, -0.005, 0.0]), _rot_z(angle) @ r0

        grasp = handle0 + [0.0, -0.005, 0.0]
        return [
            self._reach(handle0 + [0.0, -0.12, 0.0], OPEN, 0.02, 40),
            self._reach(grasp, OPEN, 0.008, 30, 0.02),
            self._push(grasp, CLOSED, never, 4, 0.05),
            Segment(lambda: on_arc(0.12), CLOSED, lambda: q[MICROWAVE_QPOS] < -0.55, 30, 0.02),
            Segment(lambda: on_arc(0.0), OPEN, never, 3),
            Segment(lambda: (self._site("microhandle_site") + [0.08, -0.12, 0.0], r0), OPEN, never, 8),
        ]

    def _kettle(self) -> list[Segment]:
        """Push the kettle from the front, low on its body, towards the back (top) burner, with the fingers open
        (a wider contact that keeps it from spinning). Push straight back along +y, following the kettle's x and
        steering the contact point against its yaw: a push to the right of the centre turns it anticlockwise, so
        a kettle that has turned anticlockwise is pushed left of centre (0.3 m per rad, at most 4 cm). Without
        the yaw term it spins off the line.

        The push ends when the kettle is far enough back, or is on the burner as the env counts it and has
        stopped moving back (it comes to rest against the burner short of the first in most episodes). Without
        the second test the arm went on pushing a kettle that no longer moved until the segment's step budget ran
        out: dozens of still frames ended by a count that no observation shows, which a policy imitating the
        demos learns as "stay still here"."""
        q, r0 = self._data.qpos, self._rot0
        kz = 1.70
        kx = float(q[KETTLE_X])

        def kettle_push():
            yaw = 2.0 * np.arctan2(q[KETTLE_QZ], q[KETTLE_QW])
            x = q[KETTLE_X] - np.clip(KETTLE_YAW_GAIN * (yaw - KETTLE_YAW_GOAL), -0.04, 0.04)
            return np.array([x, q[KETTLE_Y] - 0.13, kz]), r0

        pushed_to: list[float] = []  # the kettle's y at every step of the push so far

        def kettle_back_or_stopped() -> bool:
            pushed_to.append(float(q[KETTLE_Y]))
            stopped = (len(pushed_to) > KETTLE_STALL_STEPS
                       and pushed_to[-1] - pushed_to[-1 - KETTLE_STALL_STEPS] < KETTLE_STALL_PROGRESS)
            return q[KETTLE_Y] > 0.64 or (stopped and _kettle_on_burner(q))

        return [
            Segment(None, OPEN, self._home_reached(0.15), 20),
            self._reach([kx, 0.12, kz + 0.1], OPEN, 0.03, 30),
            self._reach([kx, 0.17, kz], OPEN, 0.02, 20),
            Segment(kettle_push, OPEN, kettle_back_or_stopped, 60, 0.03),
            self._retreat([0.0, -0.1, 0.05], OPEN, 5),
        ]

    def _light_switch(self) -> list[Segment]:
        """Roll the open gripper so its fingers straddle the lever above and below, push it left."""
        q = self._data.qpos
        light = self._site("light_site") + [0.0, 0.01, 0.0]
        rolled = _rot_y(np.pi / 2) @ self._rot0
        return [
            Segment(None, OPEN, self._home_reached(0.1), 25),
            self._reach(light + [0.08, -0.12, 0.0], OPEN, 0.02, 40, rotation=rolled),
            self._reach(light + [0.06, 0.0, 0.0], OPEN, 0.02, 15, 0.02, rotation=rolled),
            self._push(light + [-0.12, 0.0, 0.0], OPEN, lambda: q[LIGHT_QPOS] < -0.6, 40, 0.02, rotation=rolled),
            self._retreat([0.0, -0.1, 0.0], OPEN, 4, rotation=rolled),
        ]

    def _slide_cabinet(self) -> list[Segment]:
        """Push the handle from its left side to the right."""
        q = self._data.qpos
        slide = self._site("slide_site")
        return [
            self._reach(slide + [-0.09, -0.1, 0.0], CLOSED, 0.02, 40),
            self._reach(slide + [-0.07, 0.0, 0.0], CLOSED, 0.01, 30, 0.02),
            self._push(slide + [0.32, 0.0, 0.0], CLOSED, lambda: q[SLIDE_QPOS] > 0.35, 60, 0.03),
        ]

    def _home_reached(self, tol: float) -> Callable[[], bool]:
        return lambda: float(np.abs(self._data.qpos[:7] - self._home).max()) < tol

    # ------------------------------------------------------------------ control
    def _ik_step(self, position: np.ndarray, rotation: np.ndarray, speed: float) -> np.ndarray:
        mj, m, d = self._mj, self._model, self._data
        dp = position - self._ee_pos()
        dist = np.linalg.norm(dp)
        if dist > speed:
            dp *= speed / dist
        rot_err = np.clip(_rotation_error(rotation, d.site_xmat[self._ee].reshape(3, 3)), -0.1, 0.1)
        jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
        mj.mj_jacSite(m, d, jp, jr, self._ee)
        jac = np.vstack([jp[:, :7], 0.5 * jr[:, :7]])
        err = np.concatenate([dp, 0.5 * rot_err])
        qpos = d.qpos[:7]
        active = np.ones(7, dtype=bool)
        dq = np.zeros(7)
        for _ in range(3):  # drop joints that would cross a limit, re-solve with the others
            ja = jac[:, active]
            dq = np.zeros(7)
            dq[active] = ja.T @ np.linalg.solve(ja @ ja.T + 1e-4 * np.eye(6), err)
            blocked = ((qpos + dq) < self._lo + 0.02) | ((qpos + dq) > self._hi - 0.02)
            if not (blocked & active).any():
                break
            active &= ~blocked
        return dq

    def act(self, raw_obs: dict) -> tuple[np.ndarray, int]:
        if self._model is None:
            self._bind(raw_obs["model"], raw_obs["data"])
        while self._index < len(self._plan) - 1:
            _, seg = self._plan[self._index]
            if seg.done() or self._steps_in_segment >= seg.max_steps:
                self._index += 1
                self._steps_in_segment = 0
            else:
                break
        phase, seg = self._plan[self._index]
        self._steps_in_segment += 1
        if seg.target is None:
            dq = np.clip(self._home - self._data.qpos[:7], -0.08, 0.08)
        else:
            position, rotation = seg.target()
            dq = self._ik_step(position, rotation, seg.speed)
        action = np.zeros(9)
        action[:7] = SERVO_GAIN * ACTION_PER_RAD * dq
        action[7:] = seg.grip
        if self.action_noise > 0:
            action[:7] += self.rng.normal(0, self.action_noise, 7)
        return np.clip(action, -1.0, 1.0).astype(np.float32), phase
