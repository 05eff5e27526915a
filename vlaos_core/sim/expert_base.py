"""The scripted expert's machinery: the waypoint machine and the grasps every family shares.

WaypointExpert follows a list of waypoints (an absolute TCP pose function, a gripper command, a tolerance, a
wait and a guard) with a proportional step, and holds the grasp skills (pick, close on, place, hold, let go,
twist, push) the per-family skills (expert_skills.py) build on. ScriptedExpert (expert.py) composes them and
turns each subtask into its waypoints.
"""
import numpy as np

from . import scene
from .env import TabletopEnv
from .progress import wrap_quarter

Z_TRAVEL = 0.16         # TCP height for moves between waypoints, above every prop
GAIN, MIN_STEP = 0.3, 0.004
MAX_STEP = 0.7          # fraction of the action range the expert ever uses per step
YAW_GAIN, MIN_YAW_STEP = 0.35, 0.02
CLOSE_STEPS, OPEN_STEPS = 4, 3
DRAWER_YAW = np.pi / 2 - 1e-3   # just inside the yaw limit
PUSH_LEAD = 0.03                # how far ahead of the object's contact point the pusher aims
AIMED = ("holder", "socket", "box")   # receivers with millimetre tolerances: the expert aims the object, not the TCP
GRASP_ABOVE = {"lid": 0.006}    # hold the lid's knob this far above its centre, the pads clear of its plate
TWIST_GRASP_ABOVE = 0.02        # a seated peg is held this far above its centre: the pads clear the socket's rim
PAD_BELOW_TCP = scene.PAD_HALF[2] - scene.PAD_CENTER_Z   # the pads reach this far below the TCP
HOLD_LID_ANGLE, LID_OPEN_ENOUGH = 1.35, 1.2   # a chest's lid is held this far open; the other arm waits for this


def wrap_half_pi(angle: float) -> float:
    """Angle folded into [-pi/2, pi/2) (a parallel-jaw grasp is symmetric under a half turn)."""
    return (angle + np.pi / 2) % np.pi - np.pi / 2


class WaypointExpert:
    """Drives one gripper through the waypoints of its current subtask; `_plan(sub)`, the subtask's
    waypoints, is the composing class's (ScriptedExpert)."""

    def __init__(self, env: TabletopEnv):
        self.env = env
        self.abs_target = np.zeros(5, np.float32)
        self.reset()

    def reset(self):
        self._subtask = None
        self._waypoints = []
        self._wait = 0

    def act(self, ts=None) -> np.ndarray:
        env = self.env
        index = env.subtasks_completed()
        if index >= len(env.task.plan):
            index = len(env.task.plan) - 1
        if index != self._subtask or not self._waypoints:
            self._subtask = index
            self._waypoints = self._plan(env.task.plan[index])
        pose, grip, check = self._current_waypoint()
        target = env.controller_target
        new_target = self._move_towards(target, pose)
        delta = (new_target - target) / env.action_scale
        action = np.concatenate([delta, [grip]]).astype(np.float32)
        self.abs_target = np.concatenate([target + delta * env.action_scale, [grip]]).astype(np.float32)
        return np.clip(action, -1.0, 1.0)

    def _current_waypoint(self):
        """Pop reached waypoints; a waypoint is (pose fn, gripper, tolerance, wait steps, guard). A pose fn that
        returns None waits (on the other arm): the gripper holds still, and the waypoint is not reached."""
        env = self.env
        while True:
            fn, grip, tol, wait, guard = self._waypoints[0]
            if guard is not None and not guard():
                self._waypoints = self._plan(env.task.plan[self._subtask])   # lost the object: start over
                continue
            pose = fn()
            if pose is None:
                self._wait = 0
                return env.controller_target, grip, guard
            reached = (np.abs(env.controller_target - pose).max() < 1e-3 and
                       np.abs(self._ee_pose() - pose)[:3].max() < tol and
                       env.gripper_command == grip)
            if reached and self._wait >= wait and len(self._waypoints) > 1:
                self._waypoints.pop(0)
                self._wait = 0
                continue
            self._wait = self._wait + 1 if reached else 0
            return pose, grip, guard

    def _ee_pose(self):
        return self.env.ee_pose()   # an ArmView's: its own arm's

    def _move_towards(self, target, pose):
        scale = self.env.action_scale
        new = target.copy()
        error = pose[:3] - target[:3]
        dist = np.linalg.norm(error)
        if dist > 0:
            step = min(dist, np.clip(GAIN * dist, MIN_STEP, MAX_STEP * scale[0]))
            new[:3] += error * (step / dist)
        yaw_error = pose[3] - target[3]
        yaw_step = min(abs(yaw_error), np.clip(YAW_GAIN * abs(yaw_error), MIN_YAW_STEP, MAX_STEP * scale[3]))
        new[3] += np.sign(yaw_error) * yaw_step
        return new

    def _grip_now(self):
        return self.env.gripper_command

    def _grasp_yaw(self, name):
        """Of the two grasp yaws that fit a cube's faces (any yaw fits a can), the one whose open fingers
        (along the gripper's local y) point most away from nearby props."""
        env = self.env
        if env.kind(name) == "bar":   # only across it: along its length it is wider than the open fingers
            return wrap_half_pi(env.object_yaw(name))
        base = env.object_yaw(name) if env.kind(name) in scene.SQUARE_KINDS else 0.0
        here = env.object_pos(name)[:2]

        def crowding(yaw):
            finger_axis = np.array([-np.sin(yaw), np.cos(yaw)])
            cost = 0.0
            for other in env.object_names:
                if other == name or env.kind(other) == "zone":
                    continue
                offset = env.object_pos(other)[:2] - here
                free = max(np.linalg.norm(offset) - env._radius(other), 1e-3)
                cost = max(cost, abs(finger_axis @ offset) / np.linalg.norm(offset) / free)
            return cost
        return min((wrap_half_pi(base), wrap_half_pi(base + np.pi / 2)), key=crowding)

    def _pick(self, name, yaw=None, grasp_above=None):
        """grasp_above: how far above the object's centre the TCP closes on it (default GRASP_ABOVE's, else 0)."""
        env = self.env
        yaw = self._grasp_yaw(name) if yaw is None else yaw
        offset = GRASP_ABOVE.get(env.kind(name), 0.0) if grasp_above is None else grasp_above
        self._carry_yaw = yaw
        grasp_z = lambda: max(env.object_pos(name)[2] + offset, 0.02)
        at = lambda: np.array([*env.object_pos(name)[:2], grasp_z(), yaw])
        held = lambda: env.touching_both_pads(name)
        self._lift_from = None

        def lift():
            if self._lift_from is None:
                self._lift_from = at()
            return np.array([*self._lift_from[:2], Z_TRAVEL, yaw])
        return self._close_on(at) + [(lift, 1.0, 0.02, 0, held)]

    def _close_on(self, at, above=None):
        """Waypoints onto the pose fn `at`: above it at Z_TRAVEL (or at the pose fn `above`) and down to it with
        the gripper open, then closed there."""
        above = above or (lambda: np.array([*at()[:2], Z_TRAVEL, at()[3]]))
        return [(above, -1.0, 0.01, 0, None), (at, -1.0, 0.004, 0, None), (at, 1.0, 0.01, CLOSE_STEPS, None)]

    def _place(self, sub):
        env = self.env
        name = sub.obj
        # Into the drawer, turn the palm (5 cm long along local y) to lie along x, clear of the cabinet front (into
        # a chest, clear of the other gripper holding its lid).
        into_chest = bool(sub.target) and env.kind(sub.target) == "chest"
        yaw = DRAWER_YAW if sub.primitive == "put_in_drawer" or into_chest else self._carry_yaw
        held = lambda: env.touching_both_pads(name)
        spot = lambda: self._place_spot(sub)

        def release_z():
            # TCP height that puts the object's bottom 8 mm above the surface it goes on.
            offset = env.object_pos(name)[2] - self._ee_pose()[2]
            return spot()[2] + env.prop_half_height(name) + 0.008 - offset
        # Onto a tight receiver (or one receiver_size shrank), aim the object rather than the TCP: it can sit a
        # few mm off centre in the grip.
        kind = env.kind(sub.target) if sub.target else ""
        tight = kind in AIMED or (kind in scene.CONTAINER_KINDS and env.scale(sub.target) < 1.0) or \
            env.kind(name) == "bar"   # (a bar is held off its centre)
        aim = (lambda: spot()[:2] - (env.object_pos(name)[:2] - self._ee_pose()[:2])) if tight else lambda: spot()[:2]
        # Into a chest, wait (None) until the other arm holds its lid open: its lid sweeps the space above it.
        shut = lambda: into_chest and env.joint_angle(sub.target) < LID_OPEN_ENOUGH
        carry = lambda: None if shut() else np.array([*aim(), Z_TRAVEL, yaw])
        lower = lambda: np.array([*aim(), release_z(), yaw])
        return [(carry, 1.0, 0.015, 0, held), (lower, 1.0, 0.006, 1, held)] + self._let_go(yaw)

    def _hold(self, name):
        """Hold still, closed on `name`, for good (a pose fn of None is never reached); lost, the subtask starts
        over. The arm goes on holding after its subtask is done (DualArmExpert, HOLDING)."""
        return [(lambda: None, 1.0, 0.01, 0, lambda: self.env.touching_both_pads(name))]

    def _let_go(self, yaw=None, slide=None):
        """Open the gripper where it is, then rise straight up: the pose is frozen when the release begins
        (with `yaw`, at that yaw), so the opening fingers do not chase a moving target. slide: a function of
        that pose giving a point (x, y, z) the open pads move to first (asked once), and rise from."""
        frozen, slid = [], []

        def release():
            if not frozen:
                frozen.append(self._ee_pose().copy())
                if yaw is not None:
                    frozen[0][3] = yaw
            return frozen[0]

        def slide_out():
            if not slid:
                slid.append(slide(frozen[0]))
            return np.array([*slid[0], frozen[0][3]])
        away = [(slide_out, -1.0, 0.01, 0, None)] if slide else []
        retreat = lambda: np.array([*(slid[0] if slide else frozen[0])[:2], Z_TRAVEL, frozen[0][3]])
        return [(release, -1.0, 0.02, OPEN_STEPS, None), *away, (retreat, -1.0, 0.03, 0, None)]

    def _place_spot(self, sub) -> np.ndarray:
        """Where the object's bottom should go: container floor, top of the lower cube, or drawer floor."""
        env = self.env
        if sub.primitive == "stack":
            below = env.object_pos(sub.target)
            return np.array([below[0], below[1], below[2] + env.prop_half_height(sub.target)])
        if sub.primitive == "put_in_drawer":
            interior = env.drawer_local(np.zeros(3)) * -1.0       # interior floor centre, world frame
            cabinet_front = env.object_pos(env._cabinet)[1] - scene.CABINET_HALF[1]
            drawer_front = interior[1] - scene.DRAWER_INNER_HALF[1]
            return np.array([interior[0], (drawer_front + cabinet_front) / 2, interior[2]])
        centre = env.object_pos(sub.target)
        if env.kind(sub.target) == "chest":   # 2 cm in front of its middle: its lid and the gripper holding it
            centre = centre + np.array([0.0, -0.02, 0.0])   # stand over the back
        k = env.scale(sub.target)   # receiver_size's scale
        # A peg is let go with its end 5 mm inside the socket's rim (lower, the pads would hit the rim).
        floor = k * {"bowl": 0.008, "plate": scene.PLATE_TOP, "basket": 0.008, "holder": 0.008, **scene.STAND_TOPS,
                     "socket": scene.SOCKET_HEIGHT - 0.013, "box": scene.BOX_WALL_HEIGHT,
                     "chest": scene.CHEST_WALL}[env.kind(sub.target)]
        # In a basket or on a plate, pick the free spot farthest from objects already there. A shrunken
        # basket's walls come closer to the pads, which need 3.6 cm from the object's centre (they do not shrink).
        kind = env.kind(sub.target)
        reach = {"plate": 0.025, "basket": 0.04}.get(kind, 0.0)
        if kind == "basket" and k < 1.0:
            reach = min(reach, (scene.BASKET_HALF - 0.004) * k - 0.036)
        others = [env.object_pos(n)[:2] for n in env._graspable if n != sub.obj]
        candidates = [centre[:2] + np.array(o) for o in
                      ((0, 0), (reach, reach), (-reach, reach), (reach, -reach), (-reach, -reach))]
        best = max(candidates, key=lambda c: min([np.linalg.norm(c - o) for o in others] or [1.0]))
        return np.array([best[0], best[1], floor])

    def _twist(self, name, socket):
        """Grasp the peg where it stands, by its top above the socket's rim, face-aligned at a yaw in [-pi/2, 0)
        so that the turn stays inside the yaw range; turn it until its faces are 45 degrees off the axes, let go.
        A socket grown by receiver_size has a higher rim: the pads' bottom stays 2 mm above it."""
        env = self.env
        face = env.object_yaw(name)
        grasp_yaw = min(wrap_half_pi(face), wrap_half_pi(face + np.pi / 2))   # the two face-aligned yaws
        rim = scene.SOCKET_HEIGHT * env.scale(socket)
        above = max(TWIST_GRASP_ABOVE, rim + PAD_BELOW_TCP + 0.002 - env.object_pos(name)[2])
        steps = self._pick(name, yaw=grasp_yaw, grasp_above=above)[:3]   # above, down, close
        turn = np.pi / 4 - wrap_quarter(face)                                    # in (0, pi/2]
        hold = lambda: np.array([*env.object_pos(name)[:2], self._ee_pose()[2], grasp_yaw + turn])
        held = lambda: env.touching_both_pads(name)
        return steps + [(hold, 1.0, 0.01, 4, held)] + self._let_go()

    def _push(self, name, zone):
        env = self.env
        # Push along the gripper's local x: the palm reaches only 2 cm along x (5 cm along y), so the gripper
        # fits behind an object near the cabinet.
        contact = scene.CUBE_HALF + scene.PAD_HALF[0] + 0.006
        self._push_dir = None

        def direction():
            to_goal = env.object_pos(zone)[:2] - env.object_pos(name)[:2]
            return to_goal / max(np.linalg.norm(to_goal), 1e-6)

        def yaw():
            # Pads flush with the cube face most nearly facing the zone: the face is at most 45 degrees off
            # the push direction, inside the friction cone, so the cube translates instead of spinning.
            if self._push_dir is None:
                self._push_dir = direction()
                heading = np.arctan2(self._push_dir[1], self._push_dir[0])
                cube_yaw = env.object_yaw(name) if env.kind(name) == "cube" else heading
                faces = [cube_yaw + k * np.pi / 2 for k in range(4)]
                self._push_yaw = wrap_half_pi(min(faces, key=lambda f: abs(wrap_half_pi(f - heading))))
            return self._push_yaw
        behind = lambda: env.object_pos(name)[:2] - direction() * (contact + 0.02)
        # Into a dustpan, wait (None) until the other arm holds it: pushed into, a free one slides away.
        loose = lambda: env.kind(zone) == "dustpan" and not env.touching_both_pads(zone, 1 - env.arm)
        pre_above = lambda: None if loose() else np.array([*behind(), Z_TRAVEL, yaw()])
        pre_low = lambda: np.array([*behind(), 0.02, yaw()])

        def push():
            # Aim a little past the contact point on the line object -> zone, re-aimed every step, so the
            # pusher steers the object back onto the line when it drifts sideways.
            obj = env.object_pos(name)[:2]
            remaining = np.linalg.norm(env.object_pos(zone)[:2] - obj)
            return np.array([*(obj + direction() * (min(PUSH_LEAD, remaining) - contact)), 0.02, yaw()])

        def aligned():
            # The pusher must stay on the line through the object towards the zone.
            rel = self._ee_pose()[:2] - env.object_pos(name)[:2]
            d = direction()
            lateral = abs(rel[0] * d[1] - rel[1] * d[0])
            return lateral < 0.02 and rel @ d < 0
        return [(pre_above, 1.0, 0.01, 0, None), (pre_low, 1.0, 0.005, 0, None), (push, 1.0, 0.005, 0, aligned)]
