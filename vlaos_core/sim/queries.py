"""Privileged queries: where the props, parts and grippers are, what is grasped, whether the simulation is still
stable: what the scripted expert, the annotator and the oracle read.

A part of TabletopEnv (env.py), which composes it with the others: its methods read the env's MuJoCo model and
data and the ids TabletopEnv caches at construction (`_body`, `_cam`, ...).
"""
import mujoco
import numpy as np

from . import scene

# The vertex the gripper holds in each deformable primitive (an index into scene.flex_rest_vertices).
FLEX_GRASP_VERTEX = {"straighten_rope": 0, "bend_rope": scene.ROPE_VERTICES // 2, "fold_cloth": 0}
FLEX_BOUND = 1.0             # a vertex farther than this from the table's centre (m), or not finite: unstable
# MuJoCo's warnings that it reset the simulation (read after every step, in every scene)
RESET_WARNINGS = {"position": mujoco.mjtWarning.mjWARN_BADQPOS, "velocity": mujoco.mjtWarning.mjWARN_BADQVEL,
                  "acceleration": mujoco.mjtWarning.mjWARN_BADQACC}


def yaw_of_quat(q) -> float:
    w, x, y, z = q
    return float(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))


class Queries:
    def object_pos(self, name: str) -> np.ndarray:
        """A prop's body origin; a rope's or a cloth's mean vertex."""
        if name in self._flex:
            return self.flex_vertices(name).mean(axis=0)
        return self.data.xpos[self._body[name]].copy()

    def flex_vertices(self, name: str) -> np.ndarray:
        """[n, 3] a rope's or a cloth's vertices (world, m), in scene.flex_rest_vertices' order."""
        return self.data.flexvert_xpos[self._flex_verts[name]].copy()

    def unstable(self) -> str:
        """Why the simulation has blown up ("" if it has not): MuJoCo's own reset after a bad position, velocity
        or acceleration (it puts every body back at the model's rest pose and warns, so the episode cannot go
        on: a perturbed mass or a policy's wild action can cause it in any scene), or a flex's vertex not
        finite or off the table."""
        bad = [what for what, w in RESET_WARNINGS.items() if self.data.warning[w].number]
        if bad:
            return (f"MuJoCo reset the simulation after a bad {' and '.join(bad)} "
                    f"(the {'flex ' if self._flex else ''}simulation went unstable)")
        for name in self._flex:
            vertices = self.flex_vertices(name)
            if not np.all(np.isfinite(vertices)):
                return f"the {name}'s vertices are not finite (the flex simulation went unstable)"
            if np.abs(vertices).max() > FLEX_BOUND:
                return f"a vertex of the {name} is {np.abs(vertices).max():.2f} m out (the flex simulation exploded)"
        return ""

    def object_yaw(self, name: str) -> float:
        return yaw_of_quat(self.data.xquat[self._body[name]])

    def prop_half_height(self, name: str) -> float:
        return scene.prop_geometry(self._kind[name]).half_height * self.scale(name)

    def kind(self, name: str) -> str:
        return self._kind[name]

    def drawer_open(self) -> float:
        return float(self.data.qpos[self._drawer_qpos] / scene.DRAWER_TRAVEL)

    def drawer_local(self, pos) -> np.ndarray:
        """pos relative to the drawer interior's floor centre (the cabinet is never rotated)."""
        return pos - self.data.site_xpos[self._interior_site]

    def handle_pos(self) -> np.ndarray:
        return self.data.site_xpos[self._handle_site].copy()

    def _props_between_pads(self, arm: int | None = None) -> set:
        """Ids of props in contact with both finger pads of `arm` (None: of either arm), computed once per
        physics state."""
        if self._pad_cache_key != self._physics_version:
            d = self.data
            pairs = d.contact.geom[: d.ncon]
            props = np.where(d.contact.flex[: d.ncon] >= 0, self._flex_to_prop[d.contact.flex[: d.ncon]],
                             self._geom_to_prop[pairs])   # a flex side has geom -1
            self._pad_cache, self._pad_touch = [], set()
            for pads in self._arm_pads:
                touching = []
                for pad in pads:
                    hits = np.concatenate([props[pairs[:, 1] == pad, 0], props[pairs[:, 0] == pad, 1]])
                    touching.append(set(hits.tolist()))
                self._pad_cache.append((touching[0] & touching[1]) - {-1})
                self._pad_touch |= (touching[0] | touching[1]) - {-1}
            self._pad_any = set().union(*self._pad_cache)   # asked every step (the predicates' "released")
            self._pad_cache_key = self._physics_version
        return self._pad_any if arm is None else self._pad_cache[arm]

    def touching_both_pads(self, name: str, arm: int | None = None) -> bool:
        return self.object_ids[name] in self._props_between_pads(arm)

    def touching_a_pad(self, name: str) -> bool:
        """Either pad of any arm."""
        self._props_between_pads()
        return self.object_ids[name] in self._pad_touch

    def grasped_object(self, arm: int = 0) -> str | None:
        held = sorted(self._props_between_pads(arm))
        return self.object_names[held[0]] if held else None

    def arm_target(self, arm: int = 0) -> np.ndarray:
        """Absolute TCP target (x, y, z, yaw) the position servos of `arm` track."""
        return self._target[arm].copy()

    def ee_pose(self, arm: int = 0) -> np.ndarray:
        """The TCP pose (x, y, z, yaw) of `arm`."""
        return self.data.qpos[self._arm_ee_qpos[arm]].copy()

    def arm_gripper(self, arm: int = 0) -> float:
        return float(self._gripper_cmd[arm])

    @property
    def controller_target(self) -> np.ndarray:
        """The first arm's absolute TCP target (x, y, z, yaw)."""
        return self.arm_target(0)

    @property
    def gripper_command(self) -> float:
        return self.arm_gripper(0)

    def privileged(self) -> dict:
        d = self.data
        objects = {n: {"pos": self.object_pos(n), "quat": d.xquat[self._body[n]].copy()}
                   for n in self.object_names}
        out = {"objects": objects, "ee_pos": d.qpos[self._ee_qpos[:3]].copy(),
               "ee_yaw": float(d.qpos[self._ee_qpos[3]]),
               "gripper_opening": float(d.qpos[self._finger_qpos].sum()), "grasped": self.grasped_object()}
        if self._cabinet:
            out["drawer_open"] = self.drawer_open()
        out.update({f"{n}_angle": self.joint_angle(n) for n in self._hinge})
        return out

    def grasp_point(self, subtask_index: int) -> np.ndarray:
        sub = self.task.plan[subtask_index]
        if sub.primitive in ("open_drawer", "close_drawer"):
            return self.handle_pos()
        if sub.obj in self._hinge:   # where the gripper acts: the door is pushed shut on its panel
            return self.part_pos(sub.obj, "panel" if sub.primitive == "close_door" else "part")
        if sub.primitive == "lift_tray":   # the handle of the subtask's arm
            return self.handle(sub.obj, sub.arm)
        if sub.primitive == "hold_dustpan":
            return self.handle(sub.obj)
        if sub.obj in self._flex:    # the vertex it holds
            return self.flex_vertices(sub.obj)[FLEX_GRASP_VERTEX[sub.primitive]]
        return self.object_pos(sub.obj)

    # ------------------------------------------------------------------ articulated props (one hinge each)
    def joint_angle(self, name: str) -> float:
        return float(self.data.qpos[self.model.jnt_qposadr[self._hinge[name]]])

    def part_pos(self, name: str, site: str = "part") -> np.ndarray:
        """Where the gripper acts on the hinged part: the lever's tip, the door's handle (site "panel": the
        middle of the door's front face), the valve's bar."""
        return self.data.site_xpos[self._part_sites[name, site]].copy()   # ids cached: the expert asks every step

    def handle(self, name: str, index: int = 0) -> np.ndarray:
        """The centre of a prop's handle `index` (scene.HANDLES): the tray's that arm `index` holds (the first
        arm's on the -x end), the dustpan's one."""
        return self.data.geom_xpos[self._handles[name, index]].copy()

    def turned(self, name: str, point, delta: float) -> np.ndarray:
        """`point` (x, y) carried round the hinge as the joint turns by `delta` radians."""
        joint = self._hinge[name]
        centre = self.data.xanchor[joint][:2]
        angle = delta * float(np.sign(self.data.xaxis[joint][2]))
        c, s = np.cos(angle), np.sin(angle)
        offset = np.asarray(point[:2]) - centre
        return centre + np.array([c * offset[0] - s * offset[1], s * offset[0] + c * offset[1]])

    def target_object(self, subtask_index: int) -> str:
        return self.task.plan[subtask_index].obj
