"""The benchmark families beyond LIBERO's: `3d` (success depends on height and depth: a cube on the low stand
is not on the high one, a cube beside the holder is not in it) with 3D models end to end, and `assembly`
(parts fitted within millimetres: a peg on the socket's rim is not inserted, a lid 1 cm off is not on the box)
and `articulated` (hinged parts scored by their angle), and `deformable` (a rope and a cloth, MuJoCo flexes,
scored on their vertices; a flex that blows up ends its episode as a failure with its reason, the sweep goes
on), and `dual_arm` (two grippers: each on its own subtasks, or both on one tray; a bar handed from one to
the other; a chest's lid held open by one while the other puts a can in; a dustpan held while the other sweeps a
cube into it). The expert solves every task, A-S trains and is evaluated closed loop on each, and a demo file without
point clouds is refused by name for a 3D model."""
import dataclasses

import mujoco
import numpy as np
import pytest
import torch

from vlaos_core.data.annotate import AnnotationConfig, annotate_demo, reasoning
from vlaos_core.data.collect import collect
from vlaos_core.data.dataset import DatasetConfig, DatasetError
from vlaos_core.data.demos import DemoFile
from vlaos_core.data.visual_plan import parse_visual_plan
from vlaos_core.evaluate.rollouts import episodes_frame, evaluate
from vlaos_core.experiment import evaluate_run
from vlaos_core.experiment.profiles import get_profile
from vlaos_core.experiment.runner import _cut_short, run_specs
from vlaos_core.model.vla import VLAConfig
from vlaos_core.sim import EnvConfig, get_suite, get_task, make_env, make_expert, scene
from vlaos_core.train.build import build_run

POINTS = 32
TINY_VLM = dict(n_layers=2, d_model=32, n_heads=2, n_kv_heads=1, mlp_hidden=64, vit_dim=16, vit_layers=1,
                vit_heads=2, conv_dim=16, patch=8)


def _set_object(env, name, xyz):
    adr = env._qpos_adr[name]
    env.data.qpos[adr:adr + 3] = xyz
    env.data.qpos[adr + 3:adr + 7] = [1, 0, 0, 0]


@pytest.mark.parametrize("suite,n_tasks", [("3d", 10), ("assembly", 5), ("articulated", 8), ("deformable", 4),
                                           ("dual_arm", 8)])
def test_the_expert_solves_every_task_of_the_family(suite, n_tasks):
    tasks = get_suite(suite)
    assert len(tasks) == n_tasks and len({t.name for t in tasks}) == n_tasks
    for task in tasks:
        env = make_env(task, EnvConfig(image_size=32))
        env.render_observations = False
        expert = make_expert(env)
        ts = env.reset(seed=1)
        expert.reset()
        while not ts.last():
            ts = env.step(expert.act())
        assert env.success(), task.name
        env.close()


def test_only_the_height_tells_the_stands_apart_and_only_the_inside_counts_for_the_holder():
    env = make_env("3d/put_red_cube_on_high_stand", EnvConfig(image_size=32))
    env.reset(seed=0)
    for stand, other in (("high stand", "low stand"), ("low stand", "high stand")):
        top = scene.STAND_TOPS[env.kind(stand)]
        _set_object(env, "red cube", [*env.object_pos(stand)[:2], top + scene.CUBE_HALF])
        env.set_state(env.get_state())
        cube = env.object_pos("red cube")
        assert env.inside_container(cube, stand) and not env.inside_container(cube, other)
    low = env.object_pos("low stand")      # beside the stand, on the table: not on it
    assert not env.inside_container(np.array([*low[:2], scene.CUBE_HALF]), "low stand")

    env = make_env("3d/put_red_cube_in_holder", EnvConfig(image_size=32))
    env.reset(seed=0)
    holder = env.object_pos("holder")
    assert env.inside_container(np.array([*holder[:2], 0.028]), "holder")                 # resting inside
    assert not env.inside_container(np.array([*holder[:2], scene.HOLDER_HEIGHT + 0.02]), "holder")   # on the rim
    assert not env.inside_container(np.array([holder[0] + 0.07, holder[1], 0.02]), "holder")        # beside it


def test_the_near_and_far_bowls_differ_only_in_depth_from_the_camera():
    env = make_env("3d/put_red_cube_in_far_bowl", EnvConfig(image_size=32))
    env.reset(seed=0)
    far, near = env.object_pos("far bowl"), env.object_pos("near bowl")
    assert far[1] - near[1] > 0.15 and abs(far[0] - near[0]) < 0.03     # one behind the other along +y
    assert env.task.prop("far bowl").color == env.task.prop("near bowl").color


@pytest.fixture(scope="module")
def rgb_demos(tmp_path_factory):
    path = tmp_path_factory.mktemp("demos") / "rgb.hdf5"
    collect("3d", 1, path, config=EnvConfig(image_size=32), progress=False, tasks=get_suite("3d")[:1])
    return path


def test_a_demo_file_without_clouds_is_refused_by_name_for_a_3d_model(rgb_demos, tmp_path):
    with pytest.raises(DatasetError, match="no obs/point_cloud"):
        build_run(str(rgb_demos), VLAConfig(image_size=32, point_cloud=POINTS, vlm=TINY_VLM), DatasetConfig(),
                  tmp_path / "run")


@pytest.mark.parametrize("suite", ["3d", "assembly", "articulated", "deformable", "dual_arm"])
def test_action_only_trains_and_is_evaluated_closed_loop_on_each_family(suite, tmp_path):
    """A-S at smoke. On `3d` it has the 3D head (Profile.point_cloud): the demos carry clouds, training reads
    them, the evaluator's env makes them."""
    torch.set_num_threads(1)
    profile = get_profile("smoke")
    spec = profile.spec(suite, "A", (), train_steps=2, batch_size=4, demos_per_task=1, episodes_per_task=1,
                        tasks_per_suite=1, eval_max_steps=5, image_size=32)
    (record,), _ = run_specs([spec], profile, root=tmp_path, progress=False)
    resolved = record.resolved_config
    assert record.tasks[0].task == get_suite(suite)[0].name and record.tasks[0].episodes == 1
    assert record.steps_trained == 2 and record.latency_ms > 0
    points = profile.point_cloud if suite == "3d" else 0
    assert resolved["model"].get("point_cloud", 0) == points and resolved["env"].get("point_cloud", 0) == points
    assert resolved["data"]["point_cloud"] is bool(points)
    assert resolved["demos"]["file"].endswith(f"-pc{points}.hdf5" if points else "px.hdf5")
    arms = get_suite(suite)[0].arms   # the action and proprio widths come from the file: 5 and 5 per arm
    assert resolved["model"]["action_dim"] == 5 * arms and resolved["model"]["proprio_dim"] == 5 * arms
    if points:   # `eval` of the run folder observes the clouds too, batched and through select_action (its GIF)
        folder = tmp_path / "smoke" / "runs" / spec.config_hash()
        task = get_suite(suite)[0].name.split("/", 1)[1]
        assert evaluate_run.main([str(folder), "--suite", suite, "--tasks", task, "--episodes", "1", "--max-steps",
                                  "3", "--n-envs", "1", "--video", str(tmp_path / "video"), "--json"]) == 0
        assert list((tmp_path / "video").glob("*.gif"))


def test_a_peg_counts_inside_its_socket_a_lid_centred_on_its_box_and_a_twist_at_the_lock():
    env = make_env("assembly/insert_peg_then_twist_red_peg", EnvConfig(image_size=32))
    env.reset(seed=0)
    socket = env.object_pos("socket")
    seated = np.array([*socket[:2], 0.008 + scene.PEG_HALF[2]])
    assert env.inside_container(seated, "socket")
    assert not env.inside_container(seated + [0, 0, scene.SOCKET_HEIGHT], "socket")       # on the rim
    assert not env.inside_container(seated + [0.012, 0, 0], "socket")                      # beside the hole
    _set_object(env, "red peg", seated)
    env.set_state(env.get_state())
    twist = env.task.plan[1]
    assert not env.subtask_done(twist)                      # seated at its start yaw: not yet locked
    adr = env._qpos_adr["red peg"]
    env.data.qpos[adr + 3:adr + 7] = [np.cos(np.pi / 8), 0, 0, np.sin(np.pi / 8)]   # turned 45 degrees
    env.set_state(env.get_state())
    assert env.subtask_done(twist)

    env = make_env("assembly/put_lid_on_box", EnvConfig(image_size=32))
    env.reset(seed=0)
    box = env.object_pos("box")
    on_box = np.array([*box[:2], scene.BOX_WALL_HEIGHT + scene.LID_ORIGIN_Z])
    assert env.inside_container(on_box, "box")
    assert not env.inside_container(on_box + [0.01, 0, 0], "box")
    assert not env.inside_container(np.array([*box[:2], scene.LID_ORIGIN_Z]), "box")      # fallen in


def test_hinged_parts_are_scored_by_their_angle_and_their_site_turns_with_them():
    env = make_env("articulated/open_cupboard", EnvConfig(image_size=32))
    env.reset(seed=0)
    opening = env.task.plan[0]
    hinge = env.model.jnt_qposadr[env._hinge["cupboard"]]
    handle_closed = env.part_pos("cupboard")
    expected = env.turned("cupboard", handle_closed, 1.2)    # where the handle must be at 1.2 rad
    for angle, done in ((0.0, False), (1.0, False), (1.2, True)):
        env.data.qpos[hinge] = angle
        env.set_state(env.get_state())
        assert env.subtask_done(opening) is done and env.joint_angle("cupboard") == pytest.approx(angle)
    np.testing.assert_allclose(env.part_pos("cupboard")[:2], expected, atol=1e-6)
    assert env.part_pos("cupboard")[1] < handle_closed[1]    # the door opens towards the camera (-y)
    env = make_env("articulated/close_cupboard", EnvConfig(image_size=32))
    env.reset(seed=0)
    assert 1.15 <= env.joint_angle("cupboard") <= 1.35 and not env.subtask_done(env.task.plan[0])   # starts open


@pytest.mark.parametrize("task,closed_enough,open_enough", [("articulated/open_laptop", 1.1, 1.3),
                                                            ("articulated/open_toilet", 1.1, 1.3),
                                                            ("articulated/lift_bucket_handle", 1.2, 1.4)])
def test_a_lid_and_a_bail_hinged_about_x_rise_round_it_and_are_scored_by_their_angle(task, closed_enough,
                                                                                     open_enough):
    env = make_env(task, EnvConfig(image_size=32))
    env.reset(seed=0)
    sub, name = env.task.plan[0], env.task.plan[0].obj
    hinge = env.model.jnt_qposadr[env._hinge[name]]
    for angle, done in ((0.0, False), (closed_enough, False), (open_enough, True)):
        env.data.qpos[hinge] = angle
        env.set_state(env.get_state())
        assert env.subtask_done(sub) is done
        if angle == 0.0:
            rest, anchor = env.part_pos(name), env.data.xanchor[env._hinge[name]].copy()
    y, z = (rest - anchor)[1:]   # the site turns round -x through the hinge: up and back
    c, s = np.cos(open_enough), np.sin(open_enough)
    np.testing.assert_allclose(env.part_pos(name), anchor + [rest[0] - anchor[0], y * c + z * s, -y * s + z * c],
                               atol=1e-6)

def _set_flex(env, name, xy):
    """Lay the flex's vertices at `xy` [n, 2] on the table (their rest height), at rest."""
    rest = scene.flex_rest_vertices(env.kind(name))
    height = scene.prop_geometry(env.kind(name)).half_height
    env.data.qpos[env._flex_qpos[name]] = np.column_stack([xy, np.full(len(xy), height)]) - rest
    env.data.qvel[:] = 0
    env.set_state(env.get_state())


def test_a_rope_counts_straight_by_its_span_and_as_a_u_by_its_middle_and_ends():
    env = make_env("deformable/straighten_rope", EnvConfig(image_size=32))
    env.reset(seed=0)
    straighten = env.task.plan[0]
    assert not env.subtask_done(straighten)          # it starts bent
    n, step = scene.ROPE_VERTICES, scene.ROPE_SPACING
    line = np.column_stack([np.arange(n) * step - 0.12, np.zeros(n)])
    _set_flex(env, "rope", line)
    assert env.subtask_done(straighten)
    drawn = make_env(env.task, EnvConfig(image_size=64))   # (at 32 px the rope is half a pixel thick)
    drawn.reset(seed=0)
    for shift in (0.0, 0.08):   # drawn by one skin that follows its vertices: segmented where they are, as the rope
        _set_flex(drawn, "rope", line + [0.0, shift])
        rows, cols = np.nonzero(drawn.segmentation() == drawn.object_ids["rope"])
        middle = drawn.project(drawn.flex_vertices("rope")[[n // 2]])[0]   # (u, v) = (column, row)
        assert len(rows) > 10 and abs(np.median(cols) - middle[0]) < 2 and abs(np.median(rows) - middle[1]) < 2
    xyz = drawn.surface_points()["xyz"]                   # and in the point cloud, along its line
    assert np.sum((np.abs(xyz[:, 1] - 0.08) < 0.01) & (np.abs(xyz[:, 0]) < 0.12) & (xyz[:, 2] < 0.02)) >= 10
    folded = line.copy()
    folded[n // 2:, 1] = 0.03                       # the second half laid back beside the first
    folded[n // 2:, 0] = line[n // 2 - 1::-1, 0][: n - n // 2]
    _set_flex(env, "rope", folded)
    assert not env.subtask_done(straighten)

    env = make_env("deformable/bend_rope_into_u", EnvConfig(image_size=32))
    env.reset(seed=0)
    bend = env.task.plan[0]
    assert not env.subtask_done(bend)                # it starts straight
    _set_flex(env, "rope", _u(radius=0.2 * scene.ROPE_LENGTH))   # ends 0.4 L apart, the bottom 0.39 L deep: a U
    assert env.subtask_done(bend)
    _set_flex(env, "rope", _u(radius=0.35 * scene.ROPE_LENGTH))  # ends 0.7 L apart: too open
    assert not env.subtask_done(bend)


def _u(radius: float) -> np.ndarray:
    """[n, 2] a rope laid as a U: two parallel arms joined by a half circle of `radius`, at its edge length."""
    arm = (scene.ROPE_LENGTH - np.pi * radius) / 2
    s = np.arange(scene.ROPE_VERTICES) * scene.ROPE_SPACING        # arc length of each vertex
    angle = np.clip((s - arm) / radius, 0, np.pi)
    x = np.where(s < arm, -radius, np.where(s > arm + np.pi * radius, radius, -radius * np.cos(angle)))
    y = np.where(s < arm, arm - s, np.where(s > arm + np.pi * radius, s - arm - np.pi * radius,
                                            -radius * np.sin(angle)))
    return np.column_stack([x, y])


def test_a_cloth_counts_folded_when_its_corner_lies_on_the_opposite_one():
    env = make_env("deformable/fold_cloth", EnvConfig(image_size=32))
    env.reset(seed=0)
    fold = env.task.plan[0]
    flat = scene.flex_rest_vertices("cloth")[:, :2]
    _set_flex(env, "cloth", flat)
    assert not env.subtask_done(fold)
    folded = flat.copy()
    folded[0] = flat[-1] + [-0.01, 0.0]              # within FOLD_TOLERANCE of the opposite corner
    _set_flex(env, "cloth", folded)
    assert env.subtask_done(fold)
    assert env.segmentation()[env.segmentation() >= 0].size > 0   # a cloth is drawn by its flex, segmented too


class _Kick:
    """A policy that flings the scene at `speed` m/s on its first call, then holds still: a flex's vertices
    upwards (each vertex's z slide), or, in a rigid scene, every free joint's linear velocity."""
    needs_images = False

    def __init__(self, speed=1e3):
        self.speed = speed

    def bind_envs(self, envs):
        self.envs, self.kicked = envs, False

    def __call__(self, batch_obs, instructions):
        if not self.kicked:
            for env in self.envs:
                m = env.model
                if m.nflex:   # each vertex's z slide
                    dofs = [m.jnt_dofadr[m.body_jntadr[b] + 2] for b in m.flex_vertbodyid]
                else:         # each free joint's linear velocity (its first 3 dofs)
                    dofs = [m.jnt_dofadr[j] + k for j in range(m.njnt)
                            if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE for k in range(3)]
                env.data.qvel[dofs] = self.speed
            self.kicked = True
        return np.zeros((len(instructions), 1, 5), np.float32)


def test_the_manipulated_factors_recolour_a_rope_and_a_cloth_and_change_their_mass_and_friction():
    for task, drawn in (("deformable/straighten_rope", "skin_rgba"), ("deformable/fold_cloth", "flex_rgba")):
        plain = make_env(task, EnvConfig(image_size=32))
        env = make_env(task, EnvConfig(image_size=32, perturbations={"manipulated_color": 1.0, "mass": 1.0,
                                                                     "friction": 1.0}))
        plain.reset(seed=0)
        env.reset(seed=0)
        name = env.task.plan[0].obj
        bodies = env.model.flex_vertbodyid[env._flex_verts[name]]
        assert not np.allclose(getattr(env.model, drawn)[0, :3], getattr(plain.model, drawn)[0, :3])
        ratio = env.model.body_mass[bodies] / plain.model.body_mass[bodies]
        assert np.allclose(ratio, ratio[0]) and not np.isclose(ratio[0], 1.0)   # every vertex by one scale
        assert env.model.flex_friction[0, 0] < plain.model.flex_friction[0, 0]
        plain_pixels = plain.render()[plain.segmentation() == plain.object_ids[name]]
        pixels = env.render()[env.segmentation() == env.object_ids[name]]
        assert len(pixels) and np.abs(pixels.mean(0) - plain_pixels.mean(0)).max() > 10   # drawn in its new colour


def test_a_flex_that_blows_up_ends_its_episode_as_a_failure_with_its_reason():
    task = get_suite("deformable")[0]
    (result,) = evaluate(_Kick(), [task], episodes_per_task=1, n_envs=1, progress=False)
    assert not result.success and result.length == 1
    assert "the flex simulation" in result.failure, result.failure
    assert _cut_short(episodes_frame([result])) == {"cut_short": 1}   # the run's record counts it
    env = make_env(task, EnvConfig(image_size=32))
    env.reset(seed=0)
    assert env.failure == "" and env.unstable() == ""


def test_a_rigid_scene_that_mujoco_resets_ends_its_episode_as_a_failure_too():
    # Past mjMAXVAL (1e10) MuJoCo resets every body to the model's rest pose and warns: an episode that went
    # on from there would be scored on a scene it never reached (a full-strength mass perturbation did this).
    (result,) = evaluate(_Kick(speed=1e11), [get_suite("3d")[0]], episodes_per_task=1, n_envs=1, progress=False)
    assert not result.success and result.length == 1
    assert result.failure == "MuJoCo reset the simulation after a bad velocity (the simulation went unstable)"
    assert _cut_short(episodes_frame([result])) == {"cut_short": 1}


def test_the_language_reasoning_of_a_deformable_task_names_where_the_held_vertex_goes():
    for task in get_suite("deformable"):
        rng = np.random.default_rng(0)
        texts = [" ".join(reasoning(task, k, task.plan[k].obj, grasped, "move up", rng))
                 for k in range(len(task.plan)) for grasped in (None, task.plan[k].obj) for _ in range(6)]
        assert not any("drawer" in text for text in texts), task.name
    fold = get_task("deformable/fold_cloth")
    assert any("opposite corner" in " ".join(reasoning(fold, 0, "cloth", "cloth", "move up", np.random.default_rng(i)))
               for i in range(6))


def test_two_grippers_take_ten_dimensional_actions_and_each_works_its_own_subtasks():
    env = make_env("dual_arm/put_red_cube_in_left_bowl_and_put_blue_cube_in_right_bowl", EnvConfig(image_size=32))
    ts = env.reset(seed=0)
    assert env.action_spec().shape == (10,) and ts.observation["ee_states"].shape == (8,)
    assert ts.observation["gripper_states"].shape == (4,)
    left, right = ts.observation["ee_pos"][:3], ts.observation["ee_pos"][3:]
    assert left[0] < 0 < right[0]                     # the left gripper starts on the left
    ts = env.step(np.array([0, 0, 0, 0, -1, 1, 0, 0, 0, -1], np.float32))   # only the right one moves, along +x
    assert env.arm_target(1)[0] == pytest.approx(right[0] + 0.05, abs=1e-6)
    assert env.arm_target(0)[0] == pytest.approx(left[0], abs=1e-6)
    with pytest.raises(ValueError, match=r"shape \(10,\).*per arm"):
        env.step(np.zeros(5, np.float32))
    state = env.get_state()                           # both arms' targets and commands round-trip
    env.reset(seed=1)
    env.set_state(state)
    assert env.arm_target(1)[0] == pytest.approx(right[0] + 0.05, abs=1e-6)
    instruction = env.task.instruction
    assert "with the left gripper" in instruction and "with the right gripper" in instruction
    with pytest.raises(ValueError, match="expected 1 or 2 arms"):
        dataclasses.replace(env.task, arms=3)


def test_the_tray_rises_only_in_both_grippers_and_a_handover_ends_in_the_other_one():
    env = make_env("dual_arm/lift_tray_with_both_grippers", EnvConfig(image_size=32))
    env.render_observations = False
    ts = env.reset(seed=0)
    rest = env.object_pos("tray")[2]
    _set_object(env, "tray", [0.0, 0.03, rest + 0.08])
    env.set_state(env.get_state())
    assert not env.subtask_done(env.task.plan[0])          # up and level, but nobody holds it
    ts, expert = env.reset(seed=0), make_expert(env)
    for _ in range(100):                                   # the right gripper stays open where it starts
        action = expert.act()
        action[5:] = [0, 0, 0, 0, -1]
        ts = env.step(action)
    assert env.touching_both_pads("tray", 0) and env.object_pos("tray")[2] < rest + 0.01   # held, waiting, not up
    ts, expert = env.reset(seed=0), make_expert(env)
    while not ts.last():
        ts = env.step(expert.act())
    assert env.success() and all(env.touching_both_pads("tray", arm) for arm in (0, 1))
    assert env.object_pos("tray")[2] > rest + 0.05 and env.subtasks_completed() == 2   # both halves at one step

    # Grown by manipulated_size, the tray's handles lie beyond the boxes MuJoCo's midphase culls contacts by (its
    # inertial-frame tree, built at compile time): the perturbation grows those too, or the pads pass through them.
    env = make_env(env.task, EnvConfig(image_size=32, perturbations={"manipulated_size": 1.0}))
    env.render_observations = False
    ts, expert = env.reset(seed=1), make_expert(env)
    assert env.scale("tray") > 1.2
    while not ts.last():
        ts = env.step(expert.act())
    assert env.success()

    env = make_env("dual_arm/hand_over_green_bar_and_put_it_on_plate", EnvConfig(image_size=32))
    env.render_observations = False
    ts, expert = env.reset(seed=0), make_expert(env)
    assert expert.views[1].receives("green bar") and not expert.views[0].receives("green bar")
    holders = []
    while not ts.last():
        ts = env.step(expert.act())
        holders.append(tuple(env.touching_both_pads("green bar", arm) for arm in (0, 1)))
    assert env.success()
    first = holders.index((False, True))                   # the right gripper holds it alone ...
    assert (True, True) in holders[:first] and (True, False) in holders[:first]   # ... after both, after the left
    assert not env.touching_both_pads("green bar") and env.inside_container(env.object_pos("green bar"), "plate")
    assert not expert.views[1].receives("green bar")       # handed over: dropped now, it would be picked up


def test_a_chest_lid_falls_shut_unless_one_gripper_holds_it_while_the_other_puts_the_can_in():
    env = make_env("dual_arm/hold_chest_open_and_put_white_can_in_it", EnvConfig(image_size=32))
    env.render_observations = False
    ts, expert = env.reset(seed=0), make_expert(env)
    opened, lid_after_letting_go = False, []
    while not ts.last():                                   # the left gripper lets go once the lid is open, rises
        action = expert.act()
        opened = opened or env.subtasks_completed() >= 1
        if opened:
            action[:5] = [-0.5, 0, 1, 0, -1]
            lid_after_letting_go.append(env.joint_angle("chest"))
        ts = env.step(action)
    assert opened and not env.success() and lid_after_letting_go[-1] < 0.05   # shut again: no can goes in
    assert not env.inside_container(env.object_pos("white can"), "chest")
    ts, expert = env.reset(seed=0), make_expert(env)
    while not ts.last():
        ts = env.step(expert.act())
    assert env.success() and env.joint_angle("chest") > 1.1 and env.touching_both_pads("chest", 0)   # still held
    assert env.inside_container(env.object_pos("white can"), "chest") and not env.touching_both_pads("white can", 1)


def test_a_free_dustpan_slides_away_from_the_pushed_cube_and_a_held_one_takes_it_in():
    env = make_env("dual_arm/sweep_red_cube_into_held_dustpan", EnvConfig(image_size=32))
    env.render_observations = False
    ts, expert = env.reset(seed=0), make_expert(env)
    start, let_go = env.object_pos("dustpan"), False
    while not ts.last():                                   # the left gripper lets go once the right one pushes
        action = expert.act()
        let_go = let_go or env.subtasks_completed() >= 1 and env.ee_pose(1)[2] < 0.03
        if let_go:
            action[:5] = [0, 0, 1, 0, -1]
        ts = env.step(action)
    assert let_go and not env.success() and env.object_pos("dustpan")[1] - start[1] > 0.1   # pushed away
    assert not env.inside_container(env.object_pos("red cube"), "dustpan")
    ts, expert = env.reset(seed=0), make_expert(env)
    while not ts.last():
        ts = env.step(expert.act())
    assert env.success() and env.touching_both_pads("dustpan", 0)
    assert np.linalg.norm(env.object_pos("dustpan")[:2] - start[:2]) < 0.01   # held where it lay


def test_a_dual_arm_demo_is_ten_dimensional_and_its_annotations_follow_both_grippers(tmp_path):
    task = get_suite("dual_arm")[0]
    path = tmp_path / "dual.hdf5"
    collect("dual_arm", 1, path, config=EnvConfig(image_size=32), progress=False, tasks=[task])
    with DemoFile(path) as demos:
        name = demos.demo_names[0]
        demo = demos.demo(name)
        assert demos.arms(name) == 2 and demo["actions"].shape[1] == 10 and demo["obs"]["ee_states"].shape[1] == 8
        env = make_env(task, demos.env_config)
        labels = annotate_demo(env, demo, demos.seed(name), AnnotationConfig(P=8))
    cfg = AnnotationConfig(P=8)
    assert labels["flow_px"].shape[1:] == (2 * cfg.flow_len, 2)          # both grippers' flows, the first's first
    assert len(parse_visual_plan(labels["visual"][0], 8)["flow"]) == 2 * cfg.flow_len
    assert all("MOVE: left gripper: " in text and "; right gripper: " in text for text in labels["language"])
