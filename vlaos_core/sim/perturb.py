"""Scene perturbations in the spirit of COLOSSEUM: each factor is named, seeded by the episode seed,
composable with the others, and off unless its strength (0..1) is set in EnvConfig.perturbations.

Factors edit model parameters from a snapshot of their unperturbed values, so applying the same
(factors, seed) twice gives the same scene, and strength 0 gives the unperturbed scene.
`distractors` is different: it adds props when the scene is built (env.py) and places them at reset.
"""
import mujoco
import numpy as np

from .scene import AGENTVIEW_POS, AGENTVIEW_TARGET, look_at_xyaxes

PERTURBATIONS = ("object_color", "object_size", "table_color", "lighting", "distractors", "camera_pose",
                 "mass_friction")
MAX_DISTRACTORS = 3

# Model fields the factors write; snapshotted once so every reset starts from the unperturbed values.
_FIELDS = ("geom_rgba", "geom_size", "geom_rbound", "geom_aabb", "geom_friction", "body_mass", "body_inertia",
           "light_diffuse", "light_dir", "cam_pos", "cam_quat")


def validate(factors: dict) -> dict:
    unknown = sorted(set(factors) - set(PERTURBATIONS))
    if unknown:
        raise ValueError(f"unknown perturbation(s) {unknown}; expected names from {list(PERTURBATIONS)}")
    for name, strength in factors.items():
        if not isinstance(strength, (int, float)) or not 0.0 <= float(strength) <= 1.0:
            raise ValueError(f"perturbation {name!r} has strength {strength!r}; expected a number in [0, 1]")
    return {name: float(s) for name, s in factors.items()}


def num_distractors(factors: dict) -> int:
    return int(np.ceil(factors.get("distractors", 0.0) * MAX_DISTRACTORS))


class Perturber:
    def __init__(self, model: mujoco.MjModel, prop_geoms: dict[str, list[int]], graspable: list[str],
                 table_geoms: list[int]):
        self.model = model
        self.prop_geoms = prop_geoms          # prop name -> its geom ids
        self.graspable = graspable            # props whose size/mass may change
        self.table_geoms = table_geoms
        self.defaults = {f: getattr(model, f).copy() for f in _FIELDS}
        self.agentview = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, "agentview")
        self.size_scale = {name: 1.0 for name in graspable}

    def apply(self, factors: dict, seed: int) -> None:
        m = self.model
        for f, value in self.defaults.items():
            getattr(m, f)[:] = value
        self.size_scale = {name: 1.0 for name in self.graspable}
        for index, name in enumerate(PERTURBATIONS):
            strength = factors.get(name, 0.0)
            if strength > 0 and name != "distractors":
                # One stream per factor, so enabling one factor never changes another's draw.
                rng = np.random.default_rng([seed, index, 7919])
                getattr(self, "_" + name)(strength, rng)

    def _object_color(self, s, rng):
        for geoms in self.prop_geoms.values():
            rgb = rng.uniform(0, 1, 3)
            for g in geoms:
                self.model.geom_rgba[g, :3] = (1 - s) * self.model.geom_rgba[g, :3] + s * rgb

    def _object_size(self, s, rng):
        for name in self.graspable:
            scale = 1.0 + s * rng.uniform(-0.2, 0.2)
            self.size_scale[name] = scale
            for g in self.prop_geoms[name]:
                self.model.geom_size[g] *= scale
                self.model.geom_rbound[g] *= scale
                self.model.geom_aabb[g] *= scale    # centre and half extents (local frame), used by collision

    def _table_color(self, s, rng):
        rgb = rng.uniform(0, 1, 3)
        for g in self.table_geoms:
            self.model.geom_rgba[g, :3] = (1 - s) * self.model.geom_rgba[g, :3] + s * rgb

    def _lighting(self, s, rng):
        m = self.model
        m.light_diffuse[:] *= 1.0 + s * rng.uniform(-0.6, 0.6, size=(m.nlight, 1))
        m.light_diffuse[:] *= 1.0 + s * rng.uniform(-0.25, 0.25, size=m.light_diffuse.shape)  # tint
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

    def _mass_friction(self, s, rng):
        for name in self.graspable:
            mass_scale = np.exp(s * rng.uniform(-np.log(2), np.log(2)))
            friction_scale = 1.0 + s * rng.uniform(-0.3, 0.3)
            body = self.model.geom_bodyid[self.prop_geoms[name][0]]
            self.model.body_mass[body] *= mass_scale
            self.model.body_inertia[body] *= mass_scale
            for g in self.prop_geoms[name]:
                self.model.geom_friction[g, 0] *= friction_scale
