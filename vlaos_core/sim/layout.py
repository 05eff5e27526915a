"""The initial state distribution: where each prop starts (seeded layouts, free spots, a rope's bent shape, the
receivers' sizes under perturbation).

A part of TabletopEnv (env.py), which composes it with the others: its methods read the env's MuJoCo model and
data and the ids TabletopEnv caches at construction (`_body`, `_cam`, ...).
"""
import numpy as np

from . import perturb, scene

FLEX_YAW_RANGE = 0.35        # a rope or cloth starts at a uniform yaw in +-this (rad)


def curved_rope(rng) -> np.ndarray:
    """[n, 2] a rope bent in the plane, centred on its mean vertex: the heading turns with curvature
    a + b cos(pi s / L) along it (a C when a dominates, an S when b does), its edges at their rest length,
    redrawn until no two of its vertices are more than 60% of its length apart (its span: straightened is
    progress.STRAIGHT_FRACTION) and it does not cross itself."""
    n, step, length = scene.ROPE_VERTICES, scene.ROPE_SPACING, scene.ROPE_LENGTH
    s = np.arange(n - 1) * step
    for _ in range(100):
        a, b = rng.uniform(-1.5, 1.5) * np.pi / length, rng.uniform(-2.5, 2.5) * np.pi / length
        heading = np.cumsum((a + b * np.cos(np.pi * s / length)) * step)
        points = np.vstack([[0.0, 0.0], np.cumsum(step * np.column_stack([np.cos(heading), np.sin(heading)]), 0)])
        distance = np.linalg.norm(points[:, None] - points[None], axis=-1)
        neighbours = np.abs(np.subtract.outer(np.arange(n), np.arange(n))) <= 1
        if distance.max() <= 0.6 * length and distance[~neighbours].min() > 1.5 * step:
            return points - points.mean(axis=0)
    raise RuntimeError("curved_rope: no bent shape after 100 draws")


class Layout:
    def _apply_perturbations(self, seed: int):
        if seed != self._applied_seed:
            self.perturber.apply(self.config.perturbations, seed)
            self._applied_seed = seed

    def _place_props(self, rng):
        xy = self._sample_layout(rng)
        distractor_rng = np.random.default_rng([self.seed, 2])
        placed = [(xy[name], self._radius(name)) for name in xy]
        for name, kind, _ in self._prop_specs:
            draw = rng
            if name not in xy:     # a distractor: its own stream, so the task's layout draws stay as without it
                xy[name] = self._free_spot(distractor_rng, placed, self._radius(name), xy.get(self._cabinet))
                placed.append((xy[name], self._radius(name)))
                draw = distractor_rng
            x, y = xy[name]
            if name in self._flex:
                self._place_flex(name, np.array([x, y]), draw)
            elif name in self._graspable:
                yaw = (draw.uniform(-self.task.cube_yaw_range, self.task.cube_yaw_range)
                       if kind in scene.SQUARE_KINDS else 0.0)
                adr = self._qpos_adr[name]
                self.data.qpos[adr:adr + 3] = [x, y, self.prop_half_height(name)]
                self.data.qpos[adr + 3:adr + 7] = [np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]
            else:
                self.data.mocap_pos[self._mocap[name]] = [x, y, 0.0]
        if self._cabinet:
            lo, hi = self.task.drawer_open_init
            self.data.qpos[self._drawer_qpos] = rng.uniform(lo, hi) * scene.DRAWER_TRAVEL
        for joint in self._hinge.values():   # (no draw without a hinge: the other suites' layouts stay as they were)
            self.data.qpos[self.model.jnt_qposadr[joint]] = rng.uniform(*self.task.joint_init)

    def _place_flex(self, name, xy, rng):
        """The rope or cloth at `xy`, turned by a random yaw, lying on the table: at rest (straight, flat), or for
        a task whose flex_init is "curved" (the rope), bent into a random C or S of the same length
        (curved_rope)."""
        rest = scene.flex_rest_vertices(self._kind[name])
        shape = rest[:, :2]
        if self.task.flex_init == "curved":
            shape = curved_rope(rng)
        yaw = rng.uniform(-FLEX_YAW_RANGE, FLEX_YAW_RANGE)
        c, s = np.cos(yaw), np.sin(yaw)
        placed = xy + shape @ np.array([[c, s], [-s, c]])
        target = np.column_stack([placed, np.full(len(placed), scene.prop_geometry(self._kind[name]).half_height)])
        self.data.qpos[self._flex_qpos[name]] = target - rest    # each vertex body sits at its rest pose at qpos 0

    def _receiver_size_range(self, prop) -> tuple[float, float]:
        """The scales receiver_size may give this receiver at strength 1: a quarter smaller or larger, but no
        larger than its layout has room for: at the nominal positions, less both props' jitter (per axis), every
        other prop keeps its reset separation from it (a graspable one grown by a quarter, as manipulated_size
        may; another receiver at its nominal size). The reset's rejection sampling finds a layout in the rest:
        measured, every task of every suite resets under receiver_size and under all factors (10 seeds each).
        A holder and a socket only grow, a box only shrinks (perturb.py)."""
        low = 1.0 if prop.kind in perturb.GROW_ONLY else 1.0 - perturb.SIZE_RANGE
        grown = 1.0 + perturb.SIZE_RANGE

        def room(other):
            graspable = other.kind in scene.GRASPABLE_KINDS
            gap = 0.03 if graspable else 0.015
            other_radius = scene.prop_geometry(other.kind).radius * (grown if graspable else 1.0)
            free = np.linalg.norm(np.subtract(prop.xy, other.xy)) - prop.jitter - other.jitter - other_radius - gap
            return free / scene.prop_geometry(prop.kind).radius
        high = 1.0 if prop.kind in perturb.SHRINK_ONLY else grown
        return low, float(np.clip(min([room(o) for o in self.task.props if o is not prop], default=grown), 1.0, high))

    def scale(self, name: str) -> float:
        """The size a size perturbation gave this prop this episode, as a factor (1: its nominal size)."""
        return self.perturber.size_scale.get(name, 1.0)

    def _radius(self, name: str) -> float:
        return scene.prop_geometry(self._kind[name]).radius * self.scale(name)

    def min_separation(self, a: str, b: str) -> float:
        """Closest centre distance allowed at reset: footprints plus room for the open fingers (3 cm) next
        to a graspable object, 1.5 cm between fixed props."""
        gap = 0.03 if a in self._graspable or b in self._graspable else 0.015
        return self._radius(a) + self._radius(b) + gap

    def _sample_layout(self, rng) -> dict:
        """Nominal positions plus jitter, redrawn until every pair keeps its minimum separation."""
        props = self.task.props
        for _ in range(200):
            xy = {p.name: np.asarray(p.xy) + rng.uniform(-p.jitter, p.jitter, 2) for p in props}
            if all(np.linalg.norm(xy[a.name] - xy[b.name]) >= self.min_separation(a.name, b.name)
                   for i, a in enumerate(props) for b in props[i + 1:]):
                return xy
        raise RuntimeError(f"task {self.task.name}: its layout leaves no room between props at this jitter; "
                           f"move the nominal positions apart")

    def _free_spot(self, rng, placed, radius, cabinet_xy=None):
        """A table spot clear of the task's props (and of the drawer's sweep in front of the cabinet placed at
        `cabinet_xy`), for a distractor."""
        for _ in range(500):
            xy = rng.uniform([-0.27, -0.2], [0.27, 0.27])
            clear = all(np.linalg.norm(xy - other) > radius + r + 0.02 for other, r in placed)
            if clear and (cabinet_xy is None or not self._in_drawer_sweep(xy, radius, cabinet_xy)):
                return xy
        raise RuntimeError(f"task {self.task.name}: no free table spot for a distractor; use fewer distractors")

    @staticmethod
    def _in_drawer_sweep(xy, radius, cab):
        """In the open drawer's travel or where the gripper comes down to push it shut (10 cm in front of it)."""
        half_x, half_y = scene.CABINET_HALF[0] + 0.05, scene.CABINET_HALF[1]
        return (abs(xy[0] - cab[0]) < half_x + radius
                and cab[1] - half_y - scene.DRAWER_TRAVEL - 0.10 - radius < xy[1] < cab[1] + half_y + radius)
