"""The scripted expert's skills per benchmark family, composed into ScriptedExpert (expert.py): hinged parts and
drawers (ArticulatedSkills), a rope or a cloth (DeformableSkills), and the two-arm hand-over and tray lift
(TwoArmSkills). Each builds waypoints with WaypointExpert's grasps (expert_base.py).
"""
import numpy as np

from . import scene
from .expert_base import CLOSE_STEPS, DRAWER_YAW, Z_TRAVEL, wrap_half_pi
from .queries import FLEX_GRASP_VERTEX

FLEX_GRASP_Z = 0.012            # the TCP pinches a rope or cloth at the workspace's floor (the pads touch the table)
DRAG_Z = 0.03                   # a rope is dragged with the held vertex this high
HANG_Z = 0.22                   # lifted by one end this high, the 24 cm rope hangs with its far end on the table
SETTLE_STEPS = 3                # control steps for a hanging rope to stop swinging
LAY_STEPS = 20                  # control steps to lay a hanging rope down
TRAY_LIFT_Z = 0.11              # both grippers lift a tray's handles to this TCP height
HANDOVER_XY, HANDOVER_Z = np.array([0.0, 0.02]), 0.12   # a bar held out: its centre over this, the TCP this high


class ArticulatedSkills:
    """Hinged parts (env.turned, env.part_pos) and the cabinet's drawer."""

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


class DeformableSkills:
    """A rope or a cloth (env.flex_vertices)."""

    def _flex(self, sub):
        """Pinch the vertex the primitive holds (queries.FLEX_GRASP_VERTEX), the pads closing across the flex there,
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


class TwoArmSkills:
    """A tray lifted by both grippers, and a bar handed from one gripper to the other."""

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
