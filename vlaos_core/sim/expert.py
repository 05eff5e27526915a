"""Scripted expert: a closed-loop waypoint machine per primitive.

Each step it picks the current waypoint (an absolute TCP pose + gripper command) from the privileged state
and moves the controller target towards it with a proportional step (gain 0.3, floor 4 mm, cap 0.7 of the
action range), so the deltas shrink as the gripper nears its goal: a policy can read "how far" from them.
Failed grasps (the object not between both pads while lifting or carrying) restart the subtask.
"""
import dataclasses

import numpy as np

from . import scene
from .env import TabletopEnv
from .progress import wrap_quarter
from .queries import FLEX_GRASP_VERTEX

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
FLEX_GRASP_Z = 0.012            # the TCP pinches a rope or cloth at the workspace's floor (the pads touch the table)
DRAG_Z = 0.03                   # a rope is dragged with the held vertex this high
HANG_Z = 0.22                   # lifted by one end this high, the 24 cm rope hangs with its far end on the table
SETTLE_STEPS = 3                # control steps for a hanging rope to stop swinging
LAY_STEPS = 20                  # control steps to lay a hanging rope down
TRAY_LIFT_Z = 0.11              # both grippers lift a tray's handles to this TCP height
HANDOVER_XY, HANDOVER_Z = np.array([0.0, 0.02]), 0.12   # a bar held out: its centre over this, the TCP this high
HOLD_LID_ANGLE, LID_OPEN_ENOUGH = 1.35, 1.2   # a chest's lid is held this far open; the other arm waits for this


def wrap_half_pi(angle: float) -> float:
    """Angle folded into [-pi/2, pi/2) (a parallel-jaw grasp is symmetric under a half turn)."""
    return (angle + np.pi / 2) % np.pi - np.pi / 2


class ScriptedExpert:
    def __init__(self, env: TabletopEnv):
        self.env = env
        self.abs_target = np.zeros(5, np.float32)
        self.reset()

    def reset(self):
        self._subtask = None
        self._waypoints = []
        self._wait = 0

    # ------------------------------------------------------------------ public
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

    # ------------------------------------------------------------------ waypoint machine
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

    # ------------------------------------------------------------------ plans per primitive
    def _plan(self, sub):
        here = self._ee_pose().copy()
        rise = (lambda: np.array([here[0], here[1], max(Z_TRAVEL, here[2]), here[3]]), self._grip_now(), 0.03, 0,
                None)
        if sub.primitive == "pick_place" and isinstance(self.env, ArmView) and self.env.receives(sub.obj):
            return [rise] + self._take(sub.obj) + self._place(sub)
        if sub.primitive in ("pick_place", "stack", "put_in_drawer"):
            return [rise] + self._pick(sub.obj) + self._place(sub)
        if sub.primitive == "hand_over":
            return [rise] + self._hand_over(sub.obj)
        if sub.primitive == "twist":
            return [rise] + self._twist(sub.obj, sub.target)
        if sub.primitive in ("turn_faucet", "close_door"):
            return [rise] + self._push_round(sub.obj, "part" if sub.primitive == "turn_faucet" else "panel",
                                             delta=1.0 if sub.primitive == "turn_faucet" else -1.0)
        if sub.primitive == "open_door":
            return [rise] + self._pull_door(sub.obj)
        if sub.primitive == "turn_valve":
            return [rise] + self._turn_valve(sub.obj)
        if sub.primitive == "open_lid":   # the lid's tab by its sides, 5 mm in front (the pads clear the base)
            return [rise] + self._lift_round_x(sub.obj, 1.4, DRAWER_YAW, np.array([0.0, -0.005, 0.0]))
        if sub.primitive == "hold_lid":   # as open_lid, then held open until the task is done (DualArmExpert)
            return [rise] + self._lift_round_x(sub.obj, HOLD_LID_ANGLE, DRAWER_YAW, np.array([0.0, -0.005, 0.0]),
                                               hold=True)
        if sub.primitive == "hold_dustpan":   # its handle pinched across x, then held until the task is done
            at = lambda: np.array([*self.env.handle(sub.obj), DRAWER_YAW])
            return [rise] + self._close_on(at) + self._hold(sub.obj)
        if sub.primitive == "sweep":
            return [rise] + self._push(sub.obj, sub.target)
        if sub.primitive == "lift_handle":   # the bail's grip bar across its length
            return [rise] + self._lift_round_x(sub.obj, 1.45, 0.0, np.zeros(3))
        if sub.primitive == "push":
            return [rise] + self._push(sub.obj, sub.target)
        if sub.primitive == "lift_tray":
            return [rise] + self._lift_tray(sub.obj)
        if sub.primitive in FLEX_GRASP_VERTEX:
            return [rise] + self._flex(sub)
        if sub.primitive == "open_drawer":
            return [rise] + self._open_drawer()
        return [rise] + self._close_drawer()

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

    # ------------------------------------------------------------------ hinged parts (env.turned, env.part_pos)
    def _push_round(self, name, site, delta):
        """Push a hinged part round with the closed pads, turning it by `delta` in sign (+1: its joint opens,
        -1: it closes): the pusher sits behind the site, against the way it must go, and aims a little further
        round the arc every step, re-aimed from where the part is."""
        env = self.env
        contact = scene.PAD_HALF[0] + 0.012          # TCP from the surface pushed

        def heading():   # the way the site moves as the joint turns by delta (unit, world x-y)
            here = env.part_pos(name, site)[:2]
            step = env.turned(name, here, 0.05 * delta) - here
            return step / max(np.linalg.norm(step), 1e-9)
        yaw = lambda: wrap_half_pi(float(np.arctan2(*heading()[::-1])))   # pads face along the gripper's local x
        z = lambda: env.part_pos(name, site)[2] - scene.PAD_CENTER_Z
        behind = lambda: env.part_pos(name, site)[:2] - heading() * (contact + 0.02)
        push = lambda: np.array([*env.turned(name, env.part_pos(name, site)[:2], 0.3 * delta) - heading() * contact,
                                 z(), yaw()])
        return [(lambda: np.array([*behind(), Z_TRAVEL, yaw()]), 1.0, 0.01, 0, None),
                (lambda: np.array([*behind(), z(), yaw()]), 1.0, 0.005, 0, None), (push, 1.0, 0.005, 0, None)]

    def _pull_door(self, name):
        """Grasp the door's handle (pads closing along the door, as on the drawer's handle) and carry it round
        the hinge to 1.25 rad open, the wrist turning with the door; let go; rise."""
        env = self.env
        target = 1.25
        angle = lambda: env.joint_angle(name)
        yaw = lambda ahead=0.0: DRAWER_YAW - min(angle() + ahead, target)
        handle = lambda: env.part_pos(name)
        at = lambda: np.array([*handle(), yaw()])
        held = lambda: env.touching_both_pads(name)
        pull = lambda: np.array([*env.turned(name, handle()[:2], min(0.3, target - angle())), handle()[2], yaw(0.3)])
        return self._close_on(at) + [(pull, 1.0, 0.01, 0, held)] + self._let_go()

    def _turn_valve(self, name):
        """Grasp the bar across its width (its long side is 45 degrees off x at angle 0) and turn it to 1.45 rad."""
        env = self.env
        target = 1.45
        bar_yaw = lambda: wrap_half_pi(env.joint_angle(name) - np.pi / 4)   # the pads close across the bar
        grasp = lambda: np.array([*env.part_pos(name)[:2], env.part_pos(name)[2] + 0.004, bar_yaw()])
        held = lambda: env.touching_both_pads(name)
        offset = []   # the wrist's yaw less the valve's angle, fixed by the grasp

        def turn():
            if not offset:
                offset.append(self._ee_pose()[3] - env.joint_angle(name))
            return np.array([*env.part_pos(name)[:2], self._ee_pose()[2], offset[0] + target])
        return self._close_on(grasp) + [(turn, 1.0, 0.01, 3, held)] + self._let_go()

    # ------------------------------------------------------------------ a rope or a cloth (env.flex_vertices)
    def _flex(self, sub):
        """Pinch the vertex the primitive holds (env.FLEX_GRASP_VERTEX), the pads closing across the flex there,
        carry it to where the primitive wants it, aiming the vertex rather than the TCP, let go.
        - straighten_rope: lift it by one end and lay it down along a line (_lay_rope);
        - bend_rope: drag the middle sideways by 60% of the length, to the side of the table's centre;
        - fold_cloth: lift a corner and lay it on the opposite one."""
        env, name, index = self.env, sub.obj, FLEX_GRASP_VERTEX[sub.primitive]
        v = env.flex_vertices(name)
        # A rope's end is pinched 40% of the way to the next vertex: squeezed on its round tip it slips out.
        inset = 0.4 if env.kind(name) == "rope" and index in (0, len(v) - 1) else 0.0
        neighbour = 1 if index == 0 else index - 1

        def vertex():   # where the pads pinch
            w = env.flex_vertices(name)
            return w[index] + inset * (w[neighbour] - w[index])
        if env.kind(name) == "rope":   # the rope's direction there
            along = v[min(index + 1, len(v) - 1), :2] - v[max(index - 1, 0), :2]
        else:                          # a cloth's corner: its diagonal
            along = v[index, :2] - v.mean(axis=0)[:2]
        yaw = wrap_half_pi(float(np.arctan2(along[1], along[0])))   # the pads close across `along`
        held = lambda: env.touching_both_pads(name)
        at = lambda: np.array([*vertex()[:2], FLEX_GRASP_Z, yaw])
        # Down to within 8 mm: an open pad may rest on another stretch of a curled rope; it pinches all the same.
        grasp = [(lambda: np.array([*vertex()[:2], Z_TRAVEL, yaw]), -1.0, 0.01, 0, None), (at, -1.0, 0.008, 0, None),
                 (at, 1.0, 0.012, CLOSE_STEPS, None)]
        if sub.primitive == "straighten_rope":
            return grasp + self._lay_rope(name, yaw, held)
        goal = self._flex_goal(sub, v)
        carry_z = DRAG_Z if sub.primitive == "bend_rope" else 0.06   # a cloth's corner is lifted
        aim = lambda: goal[:2] - (vertex()[:2] - self._ee_pose()[:2])
        lift = lambda: np.array([*self._ee_pose()[:2], carry_z, yaw])
        carry = lambda: np.array([*aim(), carry_z, yaw])
        lower = lambda: np.array([*aim(), goal[2], yaw])
        return grasp + [(lift, 1.0, 0.01, 0, held), (carry, 1.0, 0.006, 1, held), (lower, 1.0, 0.006, 1, held)] + \
            self._let_go(yaw)

    def _lay_rope(self, name, yaw, held):
        """Lift the held end until the rope hangs from it (its far end on the table below), then lay it down
        along a straight line towards the table's centre, 95% of its length long, and pull it taut: dragging a
        curled rope by one end only drags the curl along."""
        env = self.env
        line, calls = [], [0]   # (start, end) of the TCP's path, fixed when the laying begins

        def lay():   # paced: LAY_STEPS control steps along the line, so the hanging rope does not swing
            if not line:
                start = self._ee_pose()[:3].copy()
                towards = np.array([0.0, 0.02]) - start[:2]
                towards = towards / np.linalg.norm(towards) if np.linalg.norm(towards) > 0.02 else np.array([1.0, 0.0])
                line.extend([start, np.array([*(start[:2] + towards * 0.95 * scene.ROPE_LENGTH), DRAG_Z])])
            calls[0] += 1
            start, end = line
            return np.array([*(start + (end - start) * min(1.0, calls[0] / LAY_STEPS)), yaw])
        far_end = []

        def tighten():   # laid down, the rope lies in small waves: pull on along the line until it is taut, or
            v = env.flex_vertices(name)   # until its far end has been dragged 3 cm (as taut as friction lets it be)
            if not far_end:
                far_end.append(v[-1, :2])
            if (np.linalg.norm(v[1, :2] - v[-1, :2]) >= 0.9 * scene.ROPE_LENGTH   # (its tip may fold in the pads)
                    or np.linalg.norm(v[-1, :2] - far_end[0]) > 0.03):
                return env.controller_target
            towards = (v[0, :2] - v[-1, :2]) / np.linalg.norm(v[0, :2] - v[-1, :2])
            return np.array([*(env.controller_target[:2] + towards * 0.01), DRAG_Z, yaw])
        hang = lambda: np.array([*self._ee_pose()[:2], HANG_Z, yaw])
        down = lambda: np.array([*env.controller_target[:2], FLEX_GRASP_Z, yaw])   # let go with the end on the table

        def past_tip(pose):   # open, the pads slide on 3 cm past the rope's tip before rising: rising at once,
            v = env.flex_vertices(name)   # they drag a tip caught between them
            on = (v[0, :2] - v[1, :2]) / max(np.linalg.norm(v[0, :2] - v[1, :2]), 1e-9)
            return np.array([*(pose[:2] + 0.03 * on), FLEX_GRASP_Z + 0.01])
        return [(hang, 1.0, 0.01, SETTLE_STEPS, held), (lay, 1.0, 0.006, 1, held), (tighten, 1.0, 0.01, 0, held),
                (down, 1.0, 0.008, 0, held)] + self._let_go(yaw, slide=past_tip)

    def _flex_goal(self, sub, v) -> np.ndarray:
        """Where the held vertex goes (world x, y) and the TCP's height there, from the flex's vertices `v` when
        the primitive begins."""
        if sub.primitive == "bend_rope":
            chord = v[-1, :2] - v[0, :2]
            side = np.array([-chord[1], chord[0]]) / max(np.linalg.norm(chord), 1e-9)
            middle = v[len(v) // 2, :2]
            side = side if side @ -middle >= 0 else -side
            return np.array([*(middle + side * 0.6 * scene.ROPE_LENGTH), DRAG_Z])
        # fold_cloth: onto the opposite corner, 1 cm short of it (the opening pads flick the corner outwards)
        inward = v.mean(axis=0)[:2] - v[-1, :2]
        return np.array([*(v[-1, :2] + 0.01 * inward / np.linalg.norm(inward)), 0.02])

    def _lift_round_x(self, name, target, yaw, offset, hold=False):
        """A part hinged about x (a laptop's lid, a bucket's bail): pinch it at its site (`offset` from it, at
        `yaw`) and carry it up round the hinge in the y-z plane, 0.3 rad ahead of the part each step, to
        `target` rad; let go and rise, or with `hold`, hold it there. The pinched tab or bar pivots between the
        pads as the part turns."""
        env = self.env
        site = lambda: env.part_pos(name)
        held = lambda: env.touching_both_pads(name)
        at = lambda: np.array([*(site() + offset), yaw])

        def lift():
            hinge = env.data.xanchor[env._hinge[name]]
            rel = site() - hinge
            radius, angle = np.hypot(rel[1], rel[2]), np.arctan2(rel[2], -rel[1])
            ahead = angle + min(0.3, target - env.joint_angle(name))
            return np.array([site()[0], hinge[1] - radius * np.cos(ahead), hinge[2] + radius * np.sin(ahead), yaw])
        return self._close_on(at) + [(lift, 1.0, 0.01, 0, held)] + (self._hold(name) if hold else self._let_go())

    def _lift_tray(self, name):
        """Pinch this arm's handle of the tray across its thickness, wait until the other arm holds its own, then
        rise in step with it: each arm aims 1 cm above the lower of the two, so the tray stays level."""
        env, arm = self.env, self.env.arm
        other = 1 - arm
        yaw = DRAWER_YAW   # the pads close along x
        at = lambda: np.array([*env.handle(name, arm), yaw])
        held = lambda: env.touching_both_pads(name)
        grasped = []

        def lift():
            if not grasped:
                grasped.append(self._ee_pose().copy())
            if not env.touching_both_pads(name, other):
                return grasped[0]
            lower = min(self._ee_pose()[2], env.ee_pose(other)[2])
            return np.array([*grasped[0][:2], min(lower + 0.01, TRAY_LIFT_Z), yaw])
        return self._close_on(at) + [(lift, 1.0, 0.01, 0, held)]

    # ------------------------------------------------------------------ a bar handed from one gripper to the other
    def _bar_grip(self, name, arm) -> np.ndarray:
        """Where `arm` holds a bar: scene.BAR_GRIP from its centre along it, the first arm on the -x side, the TCP
        8 mm above its axis (the pads clear the table when it lies there)."""
        yaw = self.env.object_yaw(name)
        along = np.array([np.cos(yaw), np.sin(yaw), 0.0]) * np.sign(np.cos(yaw))
        return self.env.object_pos(name) + (1 if arm else -1) * scene.BAR_GRIP * along + np.array([0, 0, 0.008])

    def _hand_over(self, name):
        """Pick the bar by this arm's end, hold it out (its centre over HANDOVER_XY, the TCP at HANDOVER_Z), wait
        until the other arm holds its own end, let go, rise."""
        env, arm = self.env, self.env.arm
        yaw = wrap_half_pi(env.object_yaw(name))   # the pads close across the bar
        at = lambda: np.array([*self._bar_grip(name, arm), yaw])
        held = lambda: env.touching_both_pads(name)
        lift = lambda: np.array([*self._ee_pose()[:2], HANDOVER_Z, yaw])
        present = lambda: np.array([*(HANDOVER_XY + self._ee_pose()[:2] - env.object_pos(name)[:2]), HANDOVER_Z, yaw])
        taken = lambda: env.controller_target if env.touching_both_pads(name, 1 - arm) else None
        return self._close_on(at) + [(lift, 1.0, 0.02, 0, held), (present, 1.0, 0.006, 1, held),
                                     (taken, 1.0, 0.01, 0, held)] + self._let_go(yaw)

    def _take(self, name):
        """Wait until the other arm holds the bar out at the handover point, grasp it by this arm's end, wait
        until the other arm lets go."""
        env, arm = self.env, self.env.arm
        other = 1 - arm
        yaw = self._carry_yaw = wrap_half_pi(env.object_yaw(name))
        held = lambda: env.touching_both_pads(name)

        def presented():
            pos = env.object_pos(name)
            return (env.touching_both_pads(name, other) and np.linalg.norm(pos[:2] - HANDOVER_XY) < 0.015 and
                    pos[2] > HANDOVER_Z - 0.03)
        above = lambda: np.array([*self._bar_grip(name, arm)[:2], Z_TRAVEL, yaw]) if presented() else None
        at = lambda: np.array([*self._bar_grip(name, arm), yaw])
        released = lambda: None if env.touching_both_pads(name, other) else env.controller_target
        return self._close_on(at, above) + [(released, 1.0, 0.01, 0, held)]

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

    def _open_drawer(self):
        env = self.env
        yaw = DRAWER_YAW                # pads close along x on the vertical handle bar
        handle = env.handle_pos
        at = lambda: np.array([*handle(), yaw])
        held = lambda: env.touching_both_pads("cabinet")
        closed_y = env.handle_pos()[1] + env.drawer_open() * scene.DRAWER_TRAVEL
        pulled = lambda: np.array([handle()[0], closed_y - scene.DRAWER_TRAVEL + 0.004, handle()[2], yaw])
        return self._close_on(at) + [(pulled, 1.0, 0.01, 0, held)] + self._let_go(yaw)

    def _close_drawer(self):
        env = self.env
        yaw = DRAWER_YAW
        standoff = 0.007 + scene.PAD_HALF[0] + 0.03
        handle = env.handle_pos
        closed_y = env.handle_pos()[1] + env.drawer_open() * scene.DRAWER_TRAVEL
        front = lambda: np.array([handle()[0], handle()[1] - standoff, Z_TRAVEL, yaw])
        low = lambda: np.array([handle()[0], handle()[1] - standoff, handle()[2], yaw])
        pushed = lambda: np.array([handle()[0], closed_y - standoff + 0.03 + 0.004, handle()[2], yaw])
        return [(front, 1.0, 0.01, 0, None), (low, 1.0, 0.006, 0, None), (pushed, 1.0, 0.005, 0, None)]


# ---------------------------------------------------------------------- two arms
class ArmView:
    """One gripper of a dual-arm env, seen as the single-arm env ScriptedExpert drives: its own subtasks (those
    naming its arm, done in order), its controller target, gripper command, joints and pads. Everything else
    (props, hinges, flexes, the physics data) is the env's own."""

    def __init__(self, env: TabletopEnv, arm: int):
        self._env, self.arm = env, arm
        self.task = dataclasses.replace(env.task, plan=tuple(s for s in env.task.plan if s.arm == arm))
        self._done = 0

    def __getattr__(self, name):   # only for what this view does not override
        return getattr(self._env, name)

    def subtasks_completed(self) -> int:
        plan = self.task.plan
        while self._done < len(plan) and self._env.subtask_done(plan[self._done]):
            self._done += 1
        return self._done

    def reset(self):
        self._done = 0

    def receives(self, name: str) -> bool:
        """Whether another arm is still to hand `name` over to this one (once it has, a dropped bar is picked up
        from where it fell)."""
        plan, done = self._env.task.plan, self._env.subtasks_completed()
        return any(s.primitive == "hand_over" and s.obj == name and s.arm != self.arm and k >= done
                   for k, s in enumerate(plan))

    def ee_pose(self, arm: int | None = None) -> np.ndarray:
        """The TCP pose of this arm (`arm`: another arm's)."""
        return self._env.ee_pose(self.arm if arm is None else arm)

    @property
    def controller_target(self) -> np.ndarray:
        return self._env.arm_target(self.arm)

    @property
    def gripper_command(self) -> float:
        return self._env.arm_gripper(self.arm)

    def touching_both_pads(self, name: str, arm: int | None = None) -> bool:
        """Between this arm's pads (`arm`: another arm's)."""
        return self._env.touching_both_pads(name, self.arm if arm is None else arm)


HOLDING = ("hold_lid", "hold_dustpan")   # primitives whose arm holds on, once done, until the whole task is done


class DualArmExpert:
    """Both grippers of a dual-arm task, each a ScriptedExpert on its ArmView working through its own subtasks
    at the same time; an arm with nothing left to do holds still, open. Where the arms work together they
    coordinate through the scene alone: lifting a tray, each rises only as far as the lower one (_lift_tray);
    handing a bar over, each waits for the other's grasp or release (_hand_over, _take); one holds a chest's lid
    open or a dustpan still (HOLDING) while the other waits for it and puts the can in (_place) or pushes the
    cube in (_push). act() is the two 5-D actions, the first arm's first."""

    def __init__(self, env: TabletopEnv):
        self.env = env
        self.views = [ArmView(env, arm) for arm in range(env.n_arms)]
        self.experts = [ScriptedExpert(view) for view in self.views]
        self.abs_target = np.zeros(5 * env.n_arms, np.float32)

    def reset(self):
        for view, expert in zip(self.views, self.experts):
            view.reset()
            expert.reset()

    def act(self, ts=None) -> np.ndarray:
        actions, targets = [], []
        task_left = self.env.subtasks_completed() < len(self.env.task.plan)
        for arm, (view, expert) in enumerate(zip(self.views, self.experts)):
            plan = view.task.plan
            holding = bool(plan) and plan[-1].primitive in HOLDING and task_left   # holds on while the other works
            if plan and (view.subtasks_completed() < len(plan) or holding):
                actions.append(expert.act())
                targets.append(expert.abs_target)
            else:
                actions.append(np.array([0, 0, 0, 0, -1], np.float32))
                targets.append(np.array([*self.env.arm_target(arm), -1.0], np.float32))
        self.abs_target = np.concatenate(targets).astype(np.float32)
        return np.concatenate(actions)


def make_expert(env: TabletopEnv):
    """The scripted expert for the env's task: one arm's or both arms'."""
    return DualArmExpert(env) if env.n_arms > 1 else ScriptedExpert(env)
