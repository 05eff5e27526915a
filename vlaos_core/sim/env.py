"""TabletopEnv: a dm_env.Environment around one task's MuJoCo scene.

Actions are float32 [5] in [-1, 1]: dx, dy, dz, dyaw (scaled by `action_scale` and added to the
controller's absolute end-effector target) and gripper (+1 close, -1 open; thresholded at 0). Control runs at
10 Hz: each step holds the target for 50 physics steps of 2 ms (25 of 4 ms with a rope or cloth,
scene.physics_timestep).
"""
from dataclasses import asdict, dataclass, field

import dm_env
import mujoco
import numpy as np
from dm_env import specs

from . import perturb, pointcloud, scene
from .tasks import Task, get_task

CAMERAS = ("agentview", "eye_in_hand")
CONTROL_PERIOD = 0.1      # s per control step (10 Hz)
SETTLE_TIME = 0.05        # s of physics after a reset, before the first observation
ACTION_SCALE = np.array([0.05, 0.05, 0.05, 0.3])          # metres / radians per step at action = 1
WORKSPACE_LOW = np.array([-0.32, -0.3, 0.012, -np.pi / 2])  # TCP target bounds (x, y, z, yaw)
WORKSPACE_HIGH = np.array([0.32, 0.32, 0.30, np.pi / 2])
# Where each gripper's TCP starts (+-3 cm), for one arm or two.
GRIPPER_STARTS = {1: [np.array([0.0, -0.12, 0.2])], 2: [np.array([-0.13, -0.12, 0.2]), np.array([0.13, -0.12, 0.2])]}
# Extra state entries stored before MuJoCo's own state (see get_state).
_HEADER = ("seed", "step", "subtasks_done", "target_x", "target_y", "target_z", "target_yaw", "gripper_cmd",
           "episode_over")   # one arm's; a second arm's target and gripper command follow the first's
_MJ_STATE = mujoco.mjtState.mjSTATE_INTEGRATION


@dataclass
class EnvConfig:
    image_size: int = 64
    cameras: tuple = CAMERAS
    depth: bool = False
    segmentation: bool = False
    perturbations: dict = field(default_factory=dict)
    point_cloud: int = 0          # points of the "point_cloud" observation [N, 6] (xyz + rgb); 0: none

    def __post_init__(self):
        self.cameras = tuple(self.cameras)
        unknown = [c for c in self.cameras if c not in CAMERAS]
        if unknown or not self.cameras:
            raise ValueError(f"EnvConfig.cameras={self.cameras!r}: expected a non-empty subset of {CAMERAS}")
        if not isinstance(self.image_size, int) or not 16 <= self.image_size <= 1024:
            raise ValueError(f"EnvConfig.image_size={self.image_size!r}: expected an int in [16, 1024]")
        self.perturbations = perturb.validate(dict(self.perturbations))
        if isinstance(self.point_cloud, bool) or not isinstance(self.point_cloud, int) or self.point_cloud < 0:
            raise ValueError(f"EnvConfig.point_cloud={self.point_cloud!r}: expected a number of points >= 0 (0: none)")

    def to_dict(self) -> dict:
        d = asdict(self)
        d["cameras"] = list(self.cameras)
        if not self.point_cloud:   # added later: absent means 0, so the settings of files collected before match
            del d["point_cloud"]
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "EnvConfig":
        known = {f for f in cls.__dataclass_fields__}
        extra = sorted(set(d) - known)
        if extra:
            raise ValueError(f"EnvConfig.from_dict: unknown keys {extra}; expected keys from {sorted(known)}")
        return cls(**d)


# Success of the articulated primitives: the hinge angle (rad) inside (low, high), and whether the gripper must
# have let go.
ARTICULATED_DONE = {"turn_faucet": ((0.9, np.inf), False), "open_door": ((1.1, np.inf), True),
                    "close_door": ((-np.inf, 0.1), False), "turn_valve": ((1.3, np.inf), True),
                    "open_lid": ((1.2, np.inf), True), "lift_handle": ((1.3, np.inf), True),
                    "hold_lid": ((1.1, np.inf), False)}
# The deformable primitives: the vertex the gripper holds (an index into scene.flex_rest_vertices), and the
# tolerances of their success predicates (see subtask_done).
FLEX_GRASP_VERTEX = {"straighten_rope": 0, "bend_rope": scene.ROPE_VERTICES // 2, "fold_cloth": 0}
STRAIGHT_FRACTION = 0.85     # straightened: two of its vertices at least this fraction of its length apart
U_DEPTH, U_WIDTH = 0.25, 0.6  # a U: the middle this fraction of the length off the ends' line, the ends this close
FOLD_TOLERANCE = 0.025       # folded: the held corner within 2.5 cm of the opposite one
TRAY_LIFT, TRAY_TILT = 0.05, np.deg2rad(10)   # lifted: 5 cm up, tilted under 10 degrees, held by both grippers
FLEX_YAW_RANGE = 0.35        # a rope or cloth starts at a uniform yaw in +-this (rad)
# Segmentation's object types as plain ints: compared with MuJoCo's enum objects, a numpy array is compared
# element by element in Python (about 9 ms a 64 px frame, most of a point cloud's cost).
SEG_GEOM, SEG_FLEX, SEG_SKIN = (int(t) for t in (mujoco.mjtObj.mjOBJ_GEOM, mujoco.mjtObj.mjOBJ_FLEX,
                                                 mujoco.mjtObj.mjOBJ_SKIN))
FLEX_DRAWN_AS = (SEG_FLEX, SEG_SKIN)   # a cloth's pixels, a rope's
FLEX_BOUND = 1.0             # a vertex farther than this from the table's centre (m), or not finite: unstable
# MuJoCo's warnings that it reset the simulation (read after every step, in every scene)
RESET_WARNINGS = {"position": mujoco.mjtWarning.mjWARN_BADQPOS, "velocity": mujoco.mjtWarning.mjWARN_BADQVEL,
                  "acceleration": mujoco.mjtWarning.mjWARN_BADQACC}


def wrap_quarter(angle: float) -> float:
    """Angle folded into [-pi/4, pi/4): a square's orientation (its faces repeat every quarter turn)."""
    return (angle + np.pi / 4) % (np.pi / 2) - np.pi / 4


def curved_rope(rng) -> np.ndarray:
    """[n, 2] a rope bent in the plane, centred on its mean vertex: the heading turns with curvature
    a + b cos(pi s / L) along it (a C when a dominates, an S when b does), its edges at their rest length,
    redrawn until no two of its vertices are more than 60% of its length apart (its span: straightened is
    STRAIGHT_FRACTION) and it does not cross itself."""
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


def yaw_of_quat(q) -> float:
    w, x, y, z = q
    return float(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))


class TabletopEnv(dm_env.Environment):
    def __init__(self, task: Task, config: EnvConfig | None = None):
        self.task = task
        self.config = config or EnvConfig()
        self.render_observations = True
        self.action_scale = ACTION_SCALE.copy()
        distractors = [(f"distractor {i + 1}", "cube" if i % 2 == 0 else "can", "gray")
                       for i in range(perturb.num_distractors(self.config.perturbations))]
        self._prop_specs = [(p.name, p.kind, p.color) for p in task.props] + distractors
        self.n_arms = task.arms
        root = scene.build_scene(self._prop_specs, self.config.image_size, self.n_arms)
        self.model = mujoco.MjModel.from_xml_string(root.to_xml_string(), root.get_assets())
        self._physics_steps = round(CONTROL_PERIOD / self.model.opt.timestep)   # per control step
        self.data = mujoco.MjData(self.model)
        self._cache_ids()
        # A rope or a cloth is perturbed as a flex (colour, mass, friction), not through its (hidden) geoms.
        rigid_geoms = {n: g for n, g in self._prop_geoms.items() if n not in self._flex}
        flexes = {n: (f, self._flex_skin[n], self.model.flex_vertbodyid[self._flex_verts[n]].tolist())
                  for n, f in self._flex.items()}
        self.perturber = perturb.Perturber(self.model, rigid_geoms, self._graspable,
                                           [self._id("geom", "table")],
                                           [self._id("geom", g) for g in ("floor", *scene.BACKDROP)],
                                           {p.name: self._receiver_size_range(p) for p in task.props
                                            if p.kind in (*scene.CONTAINER_KINDS, "zone")}, flexes)
        self._renderer = None
        self._physics_version, self._pad_cache_key = 0, -1
        self._pad_cache, self._pad_any, self._pad_touch = [], set(), set()   # per arm, any arm, either pad
        self.failure = ""     # why the episode ended early, if it did (an unstable simulation)
        self.seed = None
        self._episode_over = True
        self._reset_rng = np.random.default_rng(0)   # seeds for reset() without an explicit seed
        self._applied_seed = None

    # ------------------------------------------------------------------ ids, cached once
    def _id(self, kind: str, name: str) -> int:
        obj = {"geom": mujoco.mjtObj.mjOBJ_GEOM, "body": mujoco.mjtObj.mjOBJ_BODY,
               "joint": mujoco.mjtObj.mjOBJ_JOINT, "site": mujoco.mjtObj.mjOBJ_SITE,
               "camera": mujoco.mjtObj.mjOBJ_CAMERA, "actuator": mujoco.mjtObj.mjOBJ_ACTUATOR}[kind]
        i = mujoco.mj_name2id(self.model, obj, name)
        if i < 0:
            raise KeyError(f"scene has no {kind} named {name!r}")
        return i

    def _lookup(self, size: int, ids: dict) -> np.ndarray:
        """[size + 1] prop index of each MuJoCo id in `ids` (prop name -> id), -1 for the rest and the last slot."""
        table = np.full(size + 1, -1, np.int32)
        for name, i in ids.items():
            table[i] = self.object_ids[name]
        return table

    def _cache_ids(self):
        m = self.model
        self.object_names = [name for name, _, _ in self._prop_specs]
        self.object_ids = {name: i for i, name in enumerate(self.object_names)}
        self._kind = {name: kind for name, kind, _ in self._prop_specs}
        self._graspable = [n for n in self.object_names if self._kind[n] in scene.GRASPABLE_KINDS]
        self._flex = {n: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_FLEX, n.replace(" ", "_")) for n in self.object_names
                      if self._kind[n] in scene.DEFORMABLE_KINDS}
        self._flex_to_prop = self._lookup(m.nflex, self._flex)
        # a rope is drawn by a skin (scene._add_ball_chain_skin), a cloth by its flex (-1: no skin)
        self._flex_skin = {n: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SKIN, scene.flex_skin(n)) for n in self._flex}
        self._skin_to_prop = self._lookup(m.nskin, {n: k for n, k in self._flex_skin.items() if k >= 0})
        # each flex's vertices in MuJoCo's flex arrays, and the [n_vertices, 3] qpos addresses of their x, y, z
        # slides (at 0 a vertex sits at its rest pose)
        self._flex_verts = {n: slice(m.flex_vertadr[f], m.flex_vertadr[f] + m.flex_vertnum[f])
                            for n, f in self._flex.items()}
        self._flex_qpos = {n: np.array([m.jnt_qposadr[m.body_jntadr[b]:m.body_jntadr[b] + 3]
                                        for b in m.flex_vertbodyid[self._flex_verts[n]]]) for n in self._flex}
        self._body = {n: self._id("body", n) for n in self.object_names}
        self._prop_geoms = {}
        geom_to_prop = np.full(m.ngeom + 1, -1, np.int32)   # last slot: "no geom" in segmentation
        for name in self.object_names:
            # the prop's body and the bodies hinged or sliding on it (a drawer, a door, a lever)
            geoms = [g for g in range(m.ngeom) if m.body_rootid[m.geom_bodyid[g]] == self._body[name]]
            self._prop_geoms[name] = geoms
            geom_to_prop[geoms] = self.object_ids[name]
        self._geom_to_prop = geom_to_prop
        self._qpos_adr = {n: m.jnt_qposadr[self._id("joint", n)] for n in self._graspable}
        self._mocap = {n: m.body_mocapid[self._body[n]] for n in self.object_names
                       if n not in self._graspable and n not in self._flex}
        # [arms, ...] ids of each gripper's joints, actuators and pads (arm 0's names have no prefix)
        arms = scene.ARM_PREFIXES[:self.n_arms]
        self._arm_ee_qpos = np.array([[m.jnt_qposadr[self._id("joint", f"{p}ee_{j}")] for j in ("x", "y", "z", "yaw")]
                                      for p in arms])
        self._arm_finger_qpos = np.array([[m.jnt_qposadr[self._id("joint", f"{p}finger_{s}")]
                                           for s in ("left", "right")] for p in arms])
        self._arm_act = np.array([[self._id("actuator", f"{p}act_{a}") for a in ("x", "y", "z", "yaw")] for p in arms])
        self._finger_act = np.array([[self._id("actuator", f"{p}act_finger_{s}") for s in ("left", "right")]
                                     for p in arms])
        self._arm_pads = np.array([[self._id("geom", f"{p}pad_{s}") for s in ("left", "right")] for p in arms])
        self._ee_qpos, self._finger_qpos = self._arm_ee_qpos[0], self._arm_finger_qpos[0]   # the first arm's
        self._cabinet = next((n for n in self.object_names if self._kind[n] == "cabinet"), None)
        if self._cabinet:
            self._drawer_qpos = m.jnt_qposadr[self._id("joint", "drawer")]
            self._handle_site = self._id("site", "handle")
            self._interior_site = self._id("site", "drawer_interior")
        self._hinge = {n: self._id("joint", f"{n}:hinge") for n in self.object_names
                       if self._kind[n] in scene.ARTICULATED_KINDS}
        self._part_sites = {(n, site): self._id("site", f"{n}:{site}") for n in self._hinge   # a door also has a panel
                            for site in (("part", "panel") if self._kind[n] == "cupboard" else ("part",))}
        self._handles = {(n, i): self._id("geom", f"{n}:handle{i}") for n in self.object_names
                         for i in range(scene.HANDLES.get(self._kind[n], 0))}   # geoms: a size perturbation moves them
        self._cam = {c: self._id("camera", c) for c in CAMERAS}
        self._scenery = [self._id("geom", g) for g in ("table", "table_surface", "floor",
                                                       *scene.BACKDROP)]   # not in point clouds

    # ------------------------------------------------------------------ dm_env API
    def action_spec(self):
        """5 per arm: dx, dy, dz, dyaw, gripper (the second arm's after the first's)."""
        return specs.BoundedArray((5 * self.n_arms,), np.float32, -1.0, 1.0, name="action")

    def observation_spec(self):
        s, obs = self.config.image_size, {}
        for cam in self.config.cameras:
            obs[f"{cam}_rgb"] = specs.Array((s, s, 3), np.uint8, f"{cam}_rgb")
        if self.config.depth:
            obs["agentview_depth"] = specs.Array((s, s), np.float32, "agentview_depth")
        if self.config.segmentation:
            obs["agentview_seg"] = specs.Array((s, s), np.int32, "agentview_seg")
        if self.config.point_cloud:
            obs["point_cloud"] = specs.Array((self.config.point_cloud, 6), np.float32, "point_cloud")
        for key, n in (("ee_pos", 3), ("ee_yaw", 1), ("gripper_states", 2), ("ee_states", 4)):
            obs[key] = specs.Array((n * self.n_arms,), np.float32, key)   # arm by arm
        return obs

    def reset(self, seed: int | None = None) -> dm_env.TimeStep:
        if seed is None:
            seed = int(self._reset_rng.integers(2**31))
        if not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"reset(seed={seed!r}): expected a non-negative int")
        self.seed = int(seed)
        self._apply_perturbations(self.seed)
        rng = np.random.default_rng([self.seed, 1])
        d = self.data
        mujoco.mj_resetData(self.model, d)
        self._place_props(rng)
        self._target = np.zeros((self.n_arms, 4))
        for arm, home in enumerate(GRIPPER_STARTS[self.n_arms]):
            start = home + rng.uniform(-0.03, 0.03, 3)
            d.qpos[self._arm_ee_qpos[arm]] = [*start, 0.0]
            self._target[arm] = [*start, 0.0]
        d.qpos[self._arm_finger_qpos] = scene.FINGER_MAX_OPENING
        self._gripper_cmd = np.full(self.n_arms, -1.0)
        self._write_ctrl()
        mujoco.mj_forward(self.model, d)
        mujoco.mj_step(self.model, d, nstep=round(SETTLE_TIME / self.model.opt.timestep))   # let contacts settle
        d.time = 0.0
        self._physics_version += 1
        self._step_count = 0
        self._subtasks_done = 0
        self._episode_over = False
        self.failure = ""
        return dm_env.restart(self._observation())

    def step(self, action) -> dm_env.TimeStep:
        if self._episode_over:
            return self.reset()
        action = np.asarray(action, dtype=np.float64)
        size = 5 * self.n_arms
        if action.shape != (size,) or not np.all(np.isfinite(action)):
            raise ValueError(f"action must be a finite float array of shape ({size},) (dx, dy, dz, dyaw, gripper"
                             f"{' per arm' if self.n_arms > 1 else ''}); got shape {action.shape} {action!r}")
        action = np.clip(action, -1.0, 1.0).reshape(self.n_arms, 5)
        self._target = np.clip(self._target + action[:, :4] * self.action_scale, WORKSPACE_LOW, WORKSPACE_HIGH)
        self._gripper_cmd = np.where(action[:, 4] > 0, 1.0, -1.0)
        self._write_ctrl()
        mujoco.mj_step(self.model, self.data, nstep=self._physics_steps)
        self._physics_version += 1
        self._step_count += 1
        self.failure = self.unstable()
        if self.failure:   # the episode ends as a failure; the sweep goes on
            self._episode_over = True
            return dm_env.truncation(0.0, self._observation())
        plan = self.task.plan
        # every subtask done by now, in plan order: both arms' halves of a joint lift end at the same step
        while self._subtasks_done < len(plan) and self.subtask_done(plan[self._subtasks_done]):
            self._subtasks_done += 1
        obs = self._observation()
        if self.success():
            self._episode_over = True
            return dm_env.termination(1.0, obs)
        if self._step_count >= self.task.max_steps:
            self._episode_over = True
            return dm_env.truncation(0.0, obs)
        return dm_env.transition(0.0, obs)

    def _write_ctrl(self):
        self.data.ctrl[self._arm_act] = self._target
        # Closing aims past the closed joint limit so the squeeze force (kp x error, capped by forcerange)
        # is about the same for a 4 cm cube and a 1.4 cm handle bar.
        self.data.ctrl[self._finger_act] = np.where(self._gripper_cmd > 0, -0.02, scene.FINGER_MAX_OPENING)[:, None]

    # ------------------------------------------------------------------ initial state distribution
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

    # ------------------------------------------------------------------ observations and rendering
    def _renderer_for_size(self) -> mujoco.Renderer:
        if self._renderer is None:
            s = self.config.image_size
            self._renderer = mujoco.Renderer(self.model, s, s)
        return self._renderer

    def render(self, camera: str = "agentview") -> np.ndarray:
        if camera not in CAMERAS:
            raise ValueError(f"unknown camera {camera!r}; expected one of {CAMERAS}")
        r = self._renderer_for_size()
        r.update_scene(self.data, camera=self._cam[camera])
        return r.render()

    def depth(self, camera: str = "agentview") -> np.ndarray:
        r = self._renderer_for_size()
        r.enable_depth_rendering()
        try:
            r.update_scene(self.data, camera=self._cam[camera])
            return r.render().astype(np.float32)
        finally:
            r.disable_depth_rendering()

    def _segment(self, camera: str) -> np.ndarray:
        """[H, W, 2] MuJoCo's segmentation render: (object id, object type) per pixel."""
        r = self._renderer_for_size()
        r.enable_segmentation_rendering()
        try:
            r.update_scene(self.data, camera=self._cam[camera])
            return r.render()
        finally:
            r.disable_segmentation_rendering()

    def geom_ids(self, camera: str = "agentview", seg=None) -> np.ndarray:
        """[H, W] int: the MuJoCo geom each pixel shows, -1 for the background (and for a flex, drawn by itself
        or by a skin)."""
        seg = self._segment(camera) if seg is None else seg
        return np.where(seg[..., 1] == SEG_GEOM, seg[..., 0], -1)

    def segmentation(self, camera: str = "agentview", seg=None) -> np.ndarray:
        """[H, W] int: the prop each pixel shows (its index in object_names), -1 for anything else."""
        seg = self._segment(camera) if seg is None else seg
        props = self._geom_to_prop[self.geom_ids(camera, seg)]     # -1 indexes the "no prop" slot
        flex = seg[..., 1] == SEG_FLEX     # a cloth is drawn by its flex, not by geoms
        props[flex] = self._flex_to_prop[seg[..., 0][flex]]
        skin = seg[..., 1] == SEG_SKIN     # a rope by its skin
        props[skin] = self._skin_to_prop[seg[..., 0][skin]]
        return props

    def surface_points(self, cameras=CAMERAS) -> dict:
        """Every pixel of `cameras` that shows a prop or the gripper inside the workspace, back-projected into
        the world: {"xyz" [M, 3] metres, "rgb" [M, 3] in [0, 1], "geom" [M] geom ids, -1 on a rope or a cloth}.
        The table, the floor and the background are dropped by segmentation (pointcloud.py)."""
        parts = []
        for camera in cameras:
            cid = self._cam[camera]
            xyz = pointcloud.backproject(self.depth(camera), self.model.cam_fovy[cid], self.data.cam_xpos[cid],
                                         self.data.cam_xmat[cid])
            seg = self._segment(camera)
            geoms, rgb = self.geom_ids(camera, seg), self.render(camera)
            shown = (geoms >= 0) & ~np.isin(geoms, self._scenery) | np.isin(seg[..., 1], FLEX_DRAWN_AS)
            keep = shown & pointcloud.in_workspace(xyz)
            parts.append((xyz[keep], rgb[keep] / 255.0, geoms[keep]))
        return {key: np.concatenate([part[k] for part in parts]) for k, key in enumerate(("xyz", "rgb", "geom"))}

    def point_cloud(self, n_points: int, seed: int = 0) -> np.ndarray:
        """[n_points, 6] float32, xyz (world, m) + rgb: both cameras' surface points, farthest-point sampled
        (the first point drawn by `seed`). More points than the cameras see is a PointCloudError."""
        points = self.surface_points()
        keep = pointcloud.farthest_point_sample(points["xyz"], n_points, seed)
        return np.concatenate([points["xyz"][keep], points["rgb"][keep]], axis=1).astype(np.float32)

    def _observation(self) -> dict:
        d = self.data
        ee_pos = d.qpos[self._arm_ee_qpos[:, :3]].astype(np.float32)    # [arms, 3]
        ee_yaw = d.qpos[self._arm_ee_qpos[:, 3:]].astype(np.float32)
        obs = {"ee_pos": ee_pos.ravel(), "ee_yaw": ee_yaw.ravel(),
               "gripper_states": d.qpos[self._arm_finger_qpos].astype(np.float32).ravel(),
               "ee_states": np.concatenate([ee_pos, ee_yaw], axis=1).ravel()}
        if self.render_observations:
            obs.update(self._images())
        return obs

    def _images(self) -> dict:
        images = {f"{cam}_rgb": self.render(cam) for cam in self.config.cameras}
        if self.config.depth:
            images["agentview_depth"] = self.depth("agentview")
        if self.config.segmentation:
            images["agentview_seg"] = self.segmentation("agentview")
        if self.config.point_cloud:
            images["point_cloud"] = self.point_cloud(self.config.point_cloud)
        return images

    def observe(self) -> dict:
        obs = self._observation()
        if not self.render_observations:
            obs.update(self._images())
        return obs

    # ------------------------------------------------------------------ state save / restore
    def get_state(self) -> np.ndarray:
        if self.seed is None:
            raise RuntimeError("get_state() before reset(): there is no state yet")
        header = [self.seed, self._step_count, self._subtasks_done]
        for target, command in zip(self._target, self._gripper_cmd):
            header += [*target, command]
        header.append(float(self._episode_over))
        mj = np.empty(mujoco.mj_stateSize(self.model, _MJ_STATE))
        mujoco.mj_getState(self.model, self.data, mj, _MJ_STATE)
        return np.concatenate([np.asarray(header, np.float64), mj])

    @property
    def state_size(self) -> int:
        return self._header_size + mujoco.mj_stateSize(self.model, _MJ_STATE)

    @property
    def _header_size(self) -> int:
        return len(_HEADER) + 5 * (self.n_arms - 1)

    def set_state(self, state) -> None:
        state = np.asarray(state, np.float64)
        if state.shape != (self.state_size,):
            raise ValueError(f"set_state: expected a float64 array of shape ({self.state_size},) from get_state() "
                             f"of an env for task {self.task.name}; got shape {state.shape}")
        self.seed = int(state[0])
        self._apply_perturbations(self.seed)    # perturbations are a function of the seed
        self._step_count, self._subtasks_done = int(state[1]), int(state[2])
        arms = state[3:3 + 5 * self.n_arms].reshape(self.n_arms, 5)
        self._target, self._gripper_cmd = arms[:, :4].copy(), arms[:, 4].copy()
        self._episode_over = bool(state[3 + 5 * self.n_arms])
        mujoco.mj_setState(self.model, self.data, state[self._header_size:], _MJ_STATE)
        mujoco.mj_forward(self.model, self.data)
        self._physics_version += 1

    # ------------------------------------------------------------------ task progress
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

    # ------------------------------------------------------------------ privileged state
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

    # ------------------------------------------------------------------ camera geometry
    def camera_matrix(self, camera: str = "agentview") -> np.ndarray:
        """[3, 4] world (homogeneous) -> pixel (homogeneous), u = column, v = row, origin top-left,
        pixel (i, j) covering [j, j+1) x [i, i+1)."""
        cid = self._cam[camera]
        size = self.config.image_size
        focal = 0.5 * size / np.tan(np.deg2rad(self.model.cam_fovy[cid]) / 2)
        intrinsics = np.array([[focal, 0, size / 2], [0, focal, size / 2], [0, 0, 1.0]])
        rotation = self.data.cam_xmat[cid].reshape(3, 3)       # columns: camera x, y, z in world
        world_to_cam = np.hstack([rotation.T, -rotation.T @ self.data.cam_xpos[cid][:, None]])
        flip = np.diag([1.0, -1.0, -1.0])                      # camera looks along -z, image rows go down
        return intrinsics @ flip @ world_to_cam

    def project(self, points_world, camera: str = "agentview") -> np.ndarray:
        points = np.atleast_2d(np.asarray(points_world, np.float64))
        homogeneous = np.hstack([points, np.ones((len(points), 1))]) @ self.camera_matrix(camera).T
        return homogeneous[:, :2] / homogeneous[:, 2:3]

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


def make_env(task, config: EnvConfig | None = None) -> TabletopEnv:
    if isinstance(task, str):
        task = get_task(task)
    return TabletopEnv(task, config)
