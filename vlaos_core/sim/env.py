"""TabletopEnv: a dm_env.Environment around one task's MuJoCo scene.

TabletopEnv holds the scene, its ids, the dm_env API and state save / restore, and composes four parts, each
in its own module: Layout (the initial state distribution, layout.py), Views (cameras and observations,
views.py), Progress (subtasks and success predicates, progress.py) and Queries (privileged state, queries.py).

Actions are float32 [5] in [-1, 1]: dx, dy, dz, dyaw (scaled by `action_scale` and added to the
controller's absolute end-effector target) and gripper (+1 close, -1 open; thresholded at 0). Control runs at
10 Hz: each step holds the target for 50 physics steps of 2 ms (25 of 4 ms with a rope or cloth,
scene.physics_timestep).
"""
from dataclasses import dataclass, field

import dm_env
import mujoco
import numpy as np
from dm_env import specs

from vlaos_core.config import Config, setting

from . import perturb, scene
from .layout import Layout
from .progress import Progress
from .queries import Queries
from .tasks import Task, get_task
from .views import CAMERAS, Views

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
class EnvConfig(Config):
    image_size: int = 64
    cameras: tuple = CAMERAS
    depth: bool = False
    segmentation: bool = False
    perturbations: dict = field(default_factory=dict)
    point_cloud: int = setting(0, absent=0)   # points of the "point_cloud" observation [N, 6] (xyz + rgb); 0: none
                                              # (added later: absent from to_dict while 0, so earlier files match)

    def __post_init__(self):
        super().__post_init__()
        self.cameras = tuple(self.cameras)
        unknown = [c for c in self.cameras if c not in CAMERAS]
        if unknown or not self.cameras:
            raise ValueError(f"EnvConfig.cameras={self.cameras!r}: expected a non-empty subset of {CAMERAS}")
        if not isinstance(self.image_size, int) or not 16 <= self.image_size <= 1024:
            raise ValueError(f"EnvConfig.image_size={self.image_size!r}: expected an int in [16, 1024]")
        self.perturbations = perturb.validate(dict(self.perturbations))
        if isinstance(self.point_cloud, bool) or not isinstance(self.point_cloud, int) or self.point_cloud < 0:
            raise ValueError(f"EnvConfig.point_cloud={self.point_cloud!r}: expected a number of points >= 0 (0: none)")


class TabletopEnv(Layout, Views, Progress, Queries, dm_env.Environment):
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

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


def make_env(task, config: EnvConfig | None = None) -> TabletopEnv:
    if isinstance(task, str):
        task = get_task(task)
    return TabletopEnv(task, config)
