"""Task progress: which subtask the episode is in, each primitive's success predicate, and what counts as inside a
container.

A part of TabletopEnv (env.py), which composes it with the others: its methods read the env's MuJoCo model and
data and the ids TabletopEnv caches at construction (`_body`, `_cam`, ...).
"""
import numpy as np

from . import scene

# Success of the articulated primitives: the hinge angle (rad) inside (low, high), and whether the gripper must
# have let go.
ARTICULATED_DONE = {"turn_faucet": ((0.9, np.inf), False), "open_door": ((1.1, np.inf), True),
                    "close_door": ((-np.inf, 0.1), False), "turn_valve": ((1.3, np.inf), True),
                    "open_lid": ((1.2, np.inf), True), "lift_handle": ((1.3, np.inf), True),
                    "hold_lid": ((1.1, np.inf), False)}
# The deformable primitives' tolerances (see subtask_done).
STRAIGHT_FRACTION = 0.85     # straightened: two of its vertices at least this fraction of its length apart
U_DEPTH, U_WIDTH = 0.25, 0.6  # a U: the middle this fraction of the length off the ends' line, the ends this close
FOLD_TOLERANCE = 0.025       # folded: the held corner within 2.5 cm of the opposite one
TRAY_LIFT, TRAY_TILT = 0.05, np.deg2rad(10)   # lifted: 5 cm up, tilted under 10 degrees, held by both grippers


def wrap_quarter(angle: float) -> float:
    """Angle folded into [-pi/4, pi/4): a square's orientation (its faces repeat every quarter turn)."""
    return (angle + np.pi / 4) % (np.pi / 2) - np.pi / 4


class Progress:
    def subtask_index(self) -> int:
        return min(self._subtasks_done, len(self.task.plan) - 1)

    def subtasks_completed(self) -> int:
        return self._subtasks_done

    def success(self) -> bool:
        return self._subtasks_done == len(self.task.plan)

    def subtask_done(self, sub) -> bool:
        """Success predicate of one subtask in the current state."""
        if sub.primitive in ("open_drawer", "close_drawer"):
            fraction = self.drawer_open()
            if sub.primitive == "open_drawer":
                return fraction > 0.9 and not self.touching_both_pads(sub.obj)
            return fraction < 0.08
        pos = self.object_pos(sub.obj)
        released = not self.touching_both_pads(sub.obj)
        if sub.primitive == "push":
            zone_radius = scene.ZONE_RADIUS * self.scale(sub.target)
            return np.linalg.norm(pos[:2] - self.object_pos(sub.target)[:2]) < zone_radius - 0.01
        if sub.primitive == "stack":
            below = self.object_pos(sub.target)
            half = self.prop_half_height(sub.obj) + self.prop_half_height(sub.target)
            return (released and np.linalg.norm(pos[:2] - below[:2]) < 0.025
                    and abs(pos[2] - below[2] - half) < 0.012)
        if sub.primitive == "lift_tray":   # held up level by both grippers (tolerances at the top of this file)
            level = self.data.xmat[self._body[sub.obj]][8] > np.cos(TRAY_TILT)   # the board's normal's z
            return bool(pos[2] > self.prop_half_height(sub.obj) + TRAY_LIFT and level and
                        all(self.touching_both_pads(sub.obj, arm) for arm in range(self.n_arms)))
        if sub.primitive == "hold_dustpan":
            return self.touching_both_pads(sub.obj, sub.arm)
        if sub.primitive == "hand_over":   # the other arm holds it now, and this one has let go
            return (self.touching_both_pads(sub.obj, 1 - sub.arm) and
                    not self.touching_both_pads(sub.obj, sub.arm))
        if sub.obj in self._flex:   # let go, the pads clear of it: a rope slides in closed pads, touching one at times
            return bool(np.all(self._gripper_cmd < 0)) and not self.touching_a_pad(sub.obj) and self.flex_done(sub)
        if sub.primitive in ARTICULATED_DONE:
            angle, (low, high), needs_release = self.joint_angle(sub.obj), *ARTICULATED_DONE[sub.primitive]
            return low < angle < high and (released or not needs_release)
        if sub.primitive == "twist":   # turned to the lock: faces 45 degrees (+-8) off the socket's axes
            locked = abs(abs(wrap_quarter(self.object_yaw(sub.obj))) - np.pi / 4) < np.deg2rad(8)
            return released and locked and self.inside_container(pos, sub.target, self.prop_half_height(sub.obj))
        if sub.primitive == "put_in_drawer":
            local = self.drawer_local(pos)
            ix, iy = scene.DRAWER_INNER_HALF
            return released and abs(local[0]) < ix and abs(local[1]) < iy and local[2] < 0.06
        return released and self.inside_container(pos, sub.target, self.prop_half_height(sub.obj))

    def flex_done(self, sub) -> bool:
        """The deformable predicates, on the flex's vertices (tolerances at the top of this file)."""
        v = self.flex_vertices(sub.obj)
        ends = np.linalg.norm(v[-1, :2] - v[0, :2])
        if sub.primitive == "straighten_rope":   # its span: a tip folded back in the pads still counts as straight
            span = np.linalg.norm(v[:, None, :2] - v[None, :, :2], axis=-1).max()
            return span >= STRAIGHT_FRACTION * scene.ROPE_LENGTH
        if sub.primitive == "bend_rope":   # the middle far off the line through the ends, the ends close together
            chord = (v[-1, :2] - v[0, :2]) / max(ends, 1e-9)
            offset = v[len(v) // 2, :2] - v[0, :2]
            depth = abs(offset[0] * chord[1] - offset[1] * chord[0])
            return depth >= U_DEPTH * scene.ROPE_LENGTH and ends <= U_WIDTH * scene.ROPE_LENGTH
        return np.linalg.norm(v[0] - v[-1]) <= FOLD_TOLERANCE   # fold_cloth: the held corner on the opposite one

    def inside_container(self, pos, container: str, half_height: float | None = None) -> bool:
        """Whether an object at `pos` (its body origin, `half_height` above its base: a peg's or a lid's, as
        sized this episode; default the nominal one) is in or on `container`."""
        c = self.object_pos(container)
        kind, k = self._kind[container], self.scale(container)   # k: receiver_size's scale
        offset = pos[:2] - c[:2]
        if kind == "bowl":
            return np.linalg.norm(offset) < scene.BOWL_RADIUS * k - 0.01 and pos[2] < scene.BOWL_WALL_HEIGHT * k + 0.01
        if kind == "plate":
            return np.linalg.norm(offset) < scene.PLATE_RADIUS * k - 0.01 and pos[2] < scene.PLATE_TOP * k + 0.05
        if kind == "basket":
            return np.all(np.abs(offset) < scene.BASKET_HALF * k - 0.01) and pos[2] < scene.BASKET_WALL_HEIGHT * k
        if kind in scene.STAND_TOPS:   # resting on the top, not on the table beside it
            top = scene.STAND_TOPS[kind] * k
            return np.all(np.abs(offset) < scene.STAND_HALF * k - 0.005) and top < pos[2] < top + 0.05
        if kind == "holder":
            return np.linalg.norm(offset) < scene.HOLDER_RADIUS * k - 0.02 and pos[2] < scene.HOLDER_HEIGHT * k + 0.01
        if kind == "socket":   # centred within 8 mm, its end at least 1.5 cm below the rim
            end = pos[2] - (scene.PEG_HALF[2] if half_height is None else half_height)
            return np.linalg.norm(offset) < 0.008 and end < scene.SOCKET_HEIGHT * k - 0.015
        if kind == "box":      # a lid resting on the walls, within 6 mm of centred
            rest = scene.BOX_WALL_HEIGHT * k + (scene.LID_ORIGIN_Z if half_height is None else half_height)
            return np.all(np.abs(offset) < 0.006) and abs(pos[2] - rest) < 0.006
        if kind == "dustpan":  # on its floor, not on the ramp or the table (in the dustpan's own frame)
            local = self.data.xmat[self._body[container]].reshape(3, 3).T @ (pos - c)
            inner = np.array(scene.DUSTPAN_HALF) - 0.003 - scene.CUBE_HALF * 0.7
            return np.all(np.abs(local[:2]) < inner) and local[2] > scene.DUSTPAN_SKID + scene.DUSTPAN_FLOOR
        if kind == "chest":    # on its floor, clear of its walls
            (hx, hy), wall = scene.CHEST_HALF, scene.CHEST_WALL
            return np.all(np.abs(offset) < np.array([hx, hy]) - wall - 0.01) and pos[2] < scene.CHEST_TOP
        raise ValueError(f"{container!r} is a {kind}, not a container {(*scene.CONTAINER_KINDS, 'dustpan', 'chest')}")
