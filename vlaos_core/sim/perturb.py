"""Scene perturbations in the spirit of COLOSSEUM: each factor is named, seeded by the episode seed,
composable with the others, and off unless its strength (0..1) is set in EnvConfig.perturbations.

Factors edit model parameters from a snapshot of their unperturbed values, so applying the same
(factors, seed) twice gives the same scene, and strength 0 gives the unperturbed scene.
`distractors` is different: it adds props when the scene is built (env.py) and places them at reset.
"""
import mujoco
import numpy as np

from .scene import (
    AGENTVIEW_POS,
    AGENTVIEW_TARGET,
    BACKDROP_BOXES,
    COLLISION_ONLY_GROUP,
    HIDDEN_GROUP,
    PERTURB_TEXTURES,
    look_at_xyaxes,
)

# COLOSSEUM's 14 factors (its docs/source/overview.rst), by the kit's names, plus `lighting` (intensity and
# direction, beside COLOSSEUM's light colour), the kit's own. "Manipulated" props are the ones a gripper can
# move (cubes, cans, pegs, lids, trays, bars, ropes, cloths and the distractors), "receivers" the fixed ones
# (containers, stands, zones, the cabinet, the hinged objects); receiver_size leaves the cabinet alone (its
# drawer's travel is fixed). receiver_size comes last so that the factors before it keep their random streams
# (one per factor index, see Perturber.apply).
PERTURBATIONS = ("manipulated_color", "manipulated_texture", "manipulated_size", "receiver_color",
                 "receiver_texture", "light_color", "lighting", "table_color", "table_texture", "background_texture",
                 "distractors", "camera_pose", "mass", "friction", "receiver_size")
MAX_DISTRACTORS = 3          # COLOSSEUM places up to 2; strength 1 here gives 3
SIZE_RANGE = 0.25            # the size factors scale by 1 +- 0.25 x strength (COLOSSEUM: x0.75-1.25); a receiver
                             # grows only as far as its layout has room (layout.py), and a fit keeps working:
GROW_ONLY = ("holder", "socket")   # a quarter smaller, their openings would be narrower than a cube's / peg's diagonal
SHRINK_ONLY = ("box",)             # a quarter larger, the box would be wider than its lid
FRICTION_RANGE = (0.75, 1.0)   # friction scale at strength 1 (COLOSSEUM's range)
MASS_RANGE = 2.0             # mass scale within [1/2, 2] at strength 1

# Model fields the factors write; snapshotted once so every reset starts from the unperturbed values.
_FIELDS = ("geom_rgba", "geom_matid", "geom_group", "geom_pos", "geom_size", "geom_rbound", "geom_aabb",
           "geom_friction", "body_mass",
           "body_inertia", "bvh_aabb", "flex_rgba", "flex_friction", "skin_rgba", "light_diffuse", "light_dir",
           "cam_pos", "cam_quat")


def validate(factors: dict) -> dict:
    unknown = sorted(set(factors) - set(PERTURBATIONS))
    if unknown:
        raise ValueError(f"unknown perturbation(s) {unknown}; expected names from {list(PERTURBATIONS)}")
    for name, strength in factors.items():
        if not isinstance(strength, (int, float)) or not 0.0 <= float(strength) <= 1.0:
            raise ValueError(f"perturbation {name!r} has strength {strength!r}; expected a number in [0, 1]")
    return {name: float(s) for name, s in factors.items()}


def perturbation_sets(strength: float = 1.0) -> dict[str, dict]:
    """{label: {factor: strength}}: "none", each factor alone, then "all" of them at once (the paper's protocol:
    train unperturbed, evaluate per factor and all at once)."""
    return {"none": {}, **{factor: {factor: strength} for factor in PERTURBATIONS},
            "all": {factor: strength for factor in PERTURBATIONS}}


def num_distractors(factors: dict) -> int:
    return int(np.ceil(factors.get("distractors", 0.0) * MAX_DISTRACTORS))


class Perturber:
    def __init__(self, model: mujoco.MjModel, prop_geoms: dict[str, list[int]], graspable: list[str],
                 table_geoms: list[int], background_geoms: list[int], resizable: dict[str, tuple[float, float]],
                 flexes: dict[str, tuple[int, int, list[int]]]):
        """background_geoms: the floor, then the backdrop's geoms in scene.BACKDROP order; resizable: the
        receivers receiver_size may scale, name -> (smallest, largest) scale at strength 1 (the env's
        _receiver_size_range: their layout's room); flexes: each rope or cloth, name -> (flex id, id of the skin
        that draws it or -1, its vertex bodies). A flex is a manipulated prop for colour, mass and friction; it
        keeps its size and takes no texture (neither its flex surface nor its skin has texture coordinates)."""
        self.model = model
        self.prop_geoms = prop_geoms          # prop name -> its geom ids
        self.graspable = graspable            # the manipulated props: their size, mass and friction may change
        self.receivers = [name for name in prop_geoms if name not in graspable]
        self.resizable = resizable
        self.table_geoms, self.background_geoms = table_geoms, background_geoms
        self.defaults = {f: getattr(model, f).copy() for f in _FIELDS}
        self.agentview = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, "agentview")
        self.textures = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_MATERIAL, f"perturb_mat{i}")
                         for i in range(PERTURB_TEXTURES)]
        self.size_scale = {}                  # prop name -> the scale a size factor gave it (absent: 1)
        self.flexes = flexes

    def apply(self, factors: dict, seed: int) -> None:
        m = self.model
        for f, value in self.defaults.items():
            getattr(m, f)[:] = value
        self.size_scale = {}
        for index, name in enumerate(PERTURBATIONS):
            strength = factors.get(name, 0.0)
            if strength > 0 and name != "distractors":
                # One stream per factor, so enabling one factor never changes another's draw.
                rng = np.random.default_rng([seed, index, 7919])
                getattr(self, "_" + name)(strength, rng)

    def _recolor(self, geoms, s, rng):
        rgb = rng.uniform(0, 1, 3)
        for g in geoms:
            self.model.geom_rgba[g, :3] = (1 - s) * self.model.geom_rgba[g, :3] + s * rgb

    def _retexture(self, geoms, s, rng):
        """With probability s, the geoms take one of the scene's textured materials (scene.PERTURB_TEXTURES),
        drawn in white so the texture shows its own colours."""
        if rng.uniform() < s:
            self.model.geom_matid[geoms] = self.textures[rng.integers(len(self.textures))]
            self.model.geom_rgba[geoms] = 1.0

    def _per_prop(self, names, change, s, rng):
        """`change` (_recolor or _retexture) on each prop's geoms in turn: a draw of its own per prop."""
        for name in names:
            change(self.prop_geoms[name], s, rng)

    def _manipulated_color(self, s, rng):
        self._per_prop(self.graspable, self._recolor, s, rng)
        for flex, skin, _ in self.flexes.values():   # drawn after the rigid props', so theirs stay as they were
            rgb = rng.uniform(0, 1, 3)
            drawn = self.model.skin_rgba[skin] if skin >= 0 else self.model.flex_rgba[flex]
            drawn[:3] = (1 - s) * drawn[:3] + s * rgb

    def _receiver_color(self, s, rng):
        self._per_prop(self.receivers, self._recolor, s, rng)

    def _manipulated_texture(self, s, rng):
        self._per_prop(self.graspable, self._retexture, s, rng)

    def _receiver_texture(self, s, rng):
        self._per_prop(self.receivers, self._retexture, s, rng)

    def _table_texture(self, s, rng):
        self._retexture(self.table_geoms, s, rng)

    def _background_texture(self, s, rng):
        """With probability s the backdrop (a hidden speck otherwise, scene.py) takes its place behind the table
        and, with the floor, one of the textures."""
        if rng.uniform() < s:
            m = self.model
            for g, (size, pos) in zip(self.background_geoms[1:], BACKDROP_BOXES):
                m.geom_size[g], m.geom_pos[g], m.geom_group[g] = size, pos, 0
                m.geom_rbound[g] = np.linalg.norm(size)
                m.geom_aabb[g] = [0, 0, 0, *size]
            self._retexture(self.background_geoms, 1.0, rng)

    def _scale(self, name, scale):
        """Every geom of the prop scaled about the body's origin: its parts (a lid's knob and plate, a bowl's
        walls) move apart with it. A one-geom prop (a cube, a can) sits at the origin: only its size changes."""
        self.size_scale[name] = scale
        m = self.model
        for g in self.prop_geoms[name]:
            m.geom_size[g] *= scale
            m.geom_rbound[g] *= scale
            m.geom_aabb[g] *= scale    # centre and half extents (local frame), used by collision
            m.geom_pos[g] *= scale
        # The midphase culls contacts by each body's tree of boxes round its geoms (in its inertial frame, fixed
        # at compile time): left as built, a grown prop's outer parts would pass through a gripper's pads.
        for b in {m.geom_bodyid[g] for g in self.prop_geoms[name]}:
            nodes = slice(m.body_bvhadr[b], m.body_bvhadr[b] + m.body_bvhnum[b])
            rotation = np.zeros(9)
            mujoco.mju_quat2Mat(rotation, m.body_iquat[b])
            shift = (scale - 1.0) * rotation.reshape(3, 3).T @ m.body_ipos[b]   # body origin in the inertial frame
            m.bvh_aabb[nodes, :3] = scale * m.bvh_aabb[nodes, :3] + shift
            m.bvh_aabb[nodes, 3:] *= scale

    def _manipulated_size(self, s, rng):
        for name in self.graspable:
            self._scale(name, 1.0 + s * rng.uniform(-SIZE_RANGE, SIZE_RANGE))

    def _receiver_size(self, s, rng):
        """Each receiver scaled about its base. A drawn mesh (a bowl's or a basket's wall) cannot be rescaled in
        place, so a scaled receiver shows its collision boxes instead of its mesh."""
        m = self.model
        for name, (low, high) in self.resizable.items():
            self._scale(name, rng.uniform(1.0 - s * (1.0 - low), 1.0 + s * (high - 1.0)))
            for g in self.prop_geoms[name]:
                if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH:
                    m.geom_group[g] = HIDDEN_GROUP
                elif m.geom_group[g] == COLLISION_ONLY_GROUP:
                    m.geom_group[g] = 0

    def _table_color(self, s, rng):
        self._recolor(self.table_geoms, s, rng)

    def _light_color(self, s, rng):
        m = self.model
        m.light_diffuse[:] *= 1.0 + s * rng.uniform(-0.5, 0.5, size=m.light_diffuse.shape)   # a tint per channel

    def _lighting(self, s, rng):
        m = self.model
        m.light_diffuse[:] *= 1.0 + s * rng.uniform(-0.6, 0.6, size=(m.nlight, 1))   # brighter or dimmer
        tilted = m.light_dir + s * rng.uniform(-0.6, 0.6, size=m.light_dir.shape)
        m.light_dir[:] = tilted / np.linalg.norm(tilted, axis=1, keepdims=True)

    def _camera_pose(self, s, rng):
        pos = np.asarray(AGENTVIEW_POS) + s * rng.uniform(-0.06, 0.06, 3)
        target = np.asarray(AGENTVIEW_TARGET) + s * rng.uniform(-0.04, 0.04, 3)
        xyaxes = np.asarray(look_at_xyaxes(pos, target))
        x_axis, y_axis = xyaxes[:3], xyaxes[3:]
        rotation = np.stack([x_axis, y_axis, np.cross(x_axis, y_axis)], axis=1)
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, rotation.flatten())
        self.model.cam_pos[self.agentview] = pos
        self.model.cam_quat[self.agentview] = quat

    def _mass(self, s, rng):
        bodies = [self.model.geom_bodyid[self.prop_geoms[name][0]] for name in self.graspable]
        bodies += [vertices for _, _, vertices in self.flexes.values()]   # a flex's every vertex by one scale
        for body in bodies:
            scale = np.exp(s * rng.uniform(-np.log(MASS_RANGE), np.log(MASS_RANGE)))
            self.model.body_mass[body] *= scale
            self.model.body_inertia[body] *= scale

    def _friction(self, s, rng):
        low, high = FRICTION_RANGE
        m = self.model
        sliding = [(m.geom_friction, (self.prop_geoms[name], 0)) for name in self.graspable]
        sliding += [(m.flex_friction, (flex, 0)) for flex, _, _ in self.flexes.values()]
        for friction, index in sliding:
            friction[index] *= 1.0 - s * (1.0 - rng.uniform(low, high))
