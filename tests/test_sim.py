"""The tabletop simulator: every task solvable by the expert, determinism, exact state restore, specs,
perturbations, camera geometry, clear errors, and the bench command."""
import json

import numpy as np
import pytest

from vlaos_core.bench import sim as sim_bench
from vlaos_core.sim import (
    PERTURBATIONS,
    EnvConfig,
    ScriptedExpert,
    UnknownTaskError,
    get_suite,
    get_task,
    list_suites,
    make_env,
    make_expert,
    render_backend,
)
from vlaos_core.sim.env import CAMERAS
from vlaos_core.sim.tasks import PRIMITIVES, all_tasks
from vlaos_core.spec import SUITES

ALL_TASKS = all_tasks()
SHORT_TASK = "goal/put_red_cube_in_bowl"


def rollout(env, expert, seed):
    ts = env.reset(seed=seed)
    expert.reset()
    rewards = []
    while not ts.last():
        ts = env.step(expert.act(ts))
        rewards.append(ts.reward)
    return ts, rewards


def test_suite_sizes_and_disjoint_long_and_pretrain():
    assert tuple(list_suites()) == SUITES   # the vocabulary (spec.py) names every suite the simulator builds
    sizes = {s: len(get_suite(s)) for s in list_suites()}
    assert sizes["spatial"] == sizes["object"] == sizes["goal"] == sizes["long"] == sizes["3d"] == 10
    assert sizes["pretrain"] >= 40
    assert all(2 <= len(t.plan) <= 3 for t in get_suite("long"))
    long_plans = {t.plan for t in get_suite("long")}
    assert not long_plans & {t.plan for t in get_suite("pretrain")}
    names = [t.name for t in ALL_TASKS]
    assert len(names) == len(set(names))
    primitives = {s.primitive for t in ALL_TASKS for s in t.plan}
    assert primitives == set(PRIMITIVES)   # every primitive is used by some task
    json.dumps(get_task(SHORT_TASK).to_dict())


@pytest.mark.parametrize("task", ALL_TASKS, ids=lambda t: t.name)
def test_expert_solves_task(task):
    env = make_env(task)
    env.render_observations = False
    expert = make_expert(env)   # a dual-arm task's drives both grippers
    for seed in (0, 1):
        ts, rewards = rollout(env, expert, seed)
        assert env.success(), f"{task.name} seed {seed}: {env.subtasks_completed()}/{len(task.plan)} subtasks"
        assert rewards[-1] == 1.0 and sum(rewards) == 1.0
        assert len(rewards) < task.max_steps


def test_doing_nothing_fails_and_truncates():
    env = make_env(SHORT_TASK)
    env.render_observations = False
    env.reset(seed=0)
    for _ in range(env.task.max_steps):
        ts = env.step(np.zeros(5, np.float32))
    assert ts.last() and ts.reward == 0.0 and not env.success() and env.subtask_index() == 0


def test_specs_and_observations_match():
    env = make_env(SHORT_TASK, EnvConfig(image_size=48, depth=True, segmentation=True))
    spec = env.action_spec()
    assert spec.shape == (5,) and spec.minimum == -1.0 and spec.maximum == 1.0
    ts = env.reset(seed=3)
    obs_spec = env.observation_spec()
    assert set(ts.observation) == set(obs_spec)
    for key, s in obs_spec.items():
        s.validate(ts.observation[key])
    assert np.allclose(ts.observation["ee_states"],
                       np.concatenate([ts.observation["ee_pos"], ts.observation["ee_yaw"]]))
    assert env.action_scale.shape == (4,)
    with pytest.raises(ValueError, match="shape \\(5,\\)"):
        env.step(np.zeros(4))
    env.render_observations = False
    assert "agentview_rgb" not in env.step(np.zeros(5)).observation
    assert env.observe()["agentview_rgb"].shape == (48, 48, 3)


def test_same_seed_same_arrays_different_seed_different():
    env_a, env_b = make_env(SHORT_TASK), make_env(SHORT_TASK)
    expert_a, expert_b = ScriptedExpert(env_a), ScriptedExpert(env_b)
    ts_a, ts_b = env_a.reset(seed=5), env_b.reset(seed=5)
    for _ in range(15):
        ts_a, ts_b = env_a.step(expert_a.act(ts_a)), env_b.step(expert_b.act(ts_b))
    for key in ts_a.observation:
        np.testing.assert_array_equal(ts_a.observation[key], ts_b.observation[key], err_msg=key)
    other = env_b.reset(seed=6).observation
    assert not np.array_equal(env_a.reset(seed=5).observation["agentview_rgb"], other["agentview_rgb"])


def test_state_restore_is_exact_even_in_a_fresh_env():
    cfg = EnvConfig(perturbations={"manipulated_color": 1.0, "camera_pose": 0.5, "manipulated_size": 1.0,
                                   "background_texture": 1.0})
    env = make_env("long/put_red_cube_in_bowl_then_close_drawer", cfg)
    expert = ScriptedExpert(env)
    ts = env.reset(seed=11)
    for _ in range(25):
        ts = env.step(expert.act(ts))
    state = env.get_state()
    action = expert.act(ts)
    after = env.step(action).observation
    fresh = make_env("long/put_red_cube_in_bowl_then_close_drawer", cfg)
    fresh.reset(seed=99)                       # different seed: set_state must bring back seed 11's scene
    for restored in (env, fresh):
        restored.set_state(state)
        np.testing.assert_array_equal(restored.observe()["agentview_rgb"], ts.observation["agentview_rgb"])
        np.testing.assert_array_equal(restored.get_state(), state)
        next_obs = restored.step(action).observation
        for key in after:
            np.testing.assert_array_equal(next_obs[key], after[key], err_msg=key)
    with pytest.raises(ValueError, match="shape"):
        env.set_state(state[:-3])


def test_subtask_progress_and_privileged_state():
    env = make_env("long/open_drawer_then_put_red_cube_in_drawer_then_close_drawer")
    env.render_observations = False
    expert = ScriptedExpert(env)
    ts = env.reset(seed=2)
    seen = []
    while not ts.last():
        ts = env.step(expert.act(ts))
        seen.append(env.subtasks_completed())
        np.testing.assert_allclose(expert.abs_target[:4], env.controller_target, atol=1e-6)
    assert seen[0] == 0 and seen[-1] == 3 and all(b - a in (0, 1) for a, b in zip(seen, seen[1:]))
    p = env.privileged()
    assert p["drawer_open"] < 0.1 and set(p["objects"]) == set(env.object_names)
    assert env.target_object(1) == "red cube"
    assert env.subtask_done(env.task.plan[1])     # the cube is still inside the closed drawer


def test_expert_deltas_are_graded_not_saturated():
    env = make_env(SHORT_TASK)
    env.render_observations = False
    expert = ScriptedExpert(env)
    ts = env.reset(seed=0)
    moves = []
    while not ts.last():
        action = expert.act(ts)
        moves.append(np.linalg.norm(action[:3]))
        ts = env.step(action)
    moves = np.array(moves)
    moving = moves[moves > 0.02]
    assert moving.max() <= 0.71                      # never the full action range
    assert np.mean(moving > 0.69) < 0.3              # mostly below the cap: the size says how far
    assert len(np.unique(np.round(moving, 2))) > 15


def test_projection_lands_on_the_object_in_segmentation():
    env = make_env("object/put_red_cube_in_basket", EnvConfig(image_size=96, segmentation=True))
    ts = env.reset(seed=4)
    seg = ts.observation["agentview_seg"]
    for name in env.object_names:
        u, v = env.project(env.object_pos(name)[None], "agentview")[0]
        assert 0 <= u < 96 and 0 <= v < 96
        if env.kind(name) in ("cube", "can"):
            assert seg[int(v), int(u)] == env.object_ids[name], name
    assert set(np.unique(seg)) <= {-1, *env.object_ids.values()}
    u, v = env.project(ts.observation["ee_pos"][None], "agentview")[0]
    assert 0 <= u < 96 and 0 <= v < 96


INVISIBLE = ("mass", "friction")                 # change the physics only
PHYSICAL = INVISIBLE + ("manipulated_size", "receiver_size", "distractors")   # the ones allowed to change the physics


def scene_signature(env, seed, factor):
    """What a factor changes: the first frame, or (mass, friction: invisible) the props' physical parameters."""
    frame = env.reset(seed=seed).observation["agentview_rgb"]
    if factor in INVISIBLE:
        return np.concatenate([env.model.body_mass, env.model.geom_friction[:, 0]])
    return frame


def physics_trace(env, seed):
    """The gripper's and props' joint positions over a few fixed actions: what the physics does."""
    env.render_observations = False
    env.reset(seed=seed)
    action = np.array([0.5, 0.3, -0.4, 0.2, 1.0], np.float32)
    return np.stack([env.step(action) and env.data.qpos.copy() for _ in range(6)])


@pytest.mark.parametrize("factor", PERTURBATIONS)
def test_each_perturbation_is_seeded_and_changes_the_scene(factor):
    base = scene_signature(make_env(SHORT_TASK), 7, factor)
    env = make_env(SHORT_TASK, EnvConfig(perturbations={factor: 1.0}))
    first, again, other_seed = (scene_signature(env, seed, factor) for seed in (7, 7, 8))
    np.testing.assert_array_equal(first, again)
    assert not np.array_equal(first, base), f"{factor} did not change the frame"
    assert not np.array_equal(first, other_seed), f"{factor} did not depend on the seed"
    if factor == "distractors":
        assert sum(n.startswith("distractor") for n in env.object_names) == 3


@pytest.mark.parametrize("factor", [f for f in PERTURBATIONS if f != "distractors"])
def test_each_perturbation_changes_what_it_names_and_nothing_else(factor):
    plain, perturbed = make_env(SHORT_TASK), make_env(SHORT_TASK, EnvConfig(perturbations={factor: 1.0}))
    if factor in INVISIBLE:   # mass and friction leave every pixel alone (their parameters change: test above)
        views = [e.reset(seed=7).observation[f"{cam}_rgb"] for e in (plain, perturbed) for cam in CAMERAS]
        np.testing.assert_array_equal(views[:2], views[2:])
        return
    if factor == "receiver_size":   # the fixed props' geometry (a gripper in motion may not touch them)
        for env in (plain, perturbed):
            env.reset(seed=7)
        sizes = lambda env, names: np.concatenate([env.model.geom_size[env._prop_geoms[n]].ravel() for n in names])
        receivers = [n for n in plain.object_names if n not in plain._graspable]
        assert not np.array_equal(sizes(plain, receivers), sizes(perturbed, receivers))
        np.testing.assert_array_equal(sizes(plain, plain._graspable), sizes(perturbed, perturbed._graspable))
        return
    same_physics = np.array_equal(physics_trace(plain, 7), physics_trace(perturbed, 7))
    assert same_physics == (factor not in PHYSICAL), f"{factor}: physics {'unchanged' if same_physics else 'changed'}"


def test_perturbations_compose_and_the_expert_still_succeeds():
    env = make_env(SHORT_TASK, EnvConfig(perturbations={name: 0.5 for name in PERTURBATIONS}))
    env.render_observations = False
    ts, _ = rollout(env, ScriptedExpert(env), seed=0)
    assert env.success()


def test_bad_names_and_configs_give_clear_errors():
    with pytest.raises(UnknownTaskError, match="unknown suite 'spatail'.*spatial"):
        get_suite("spatail")
    with pytest.raises(UnknownTaskError, match="long/put_red_cube_in_bowl_then_close_drawer"):
        get_task("long/put_red_cube_in_bowl_then_close_drawr")
    with pytest.raises(UnknownTaskError, match="'nosuite/x'.*spatial, object, goal, long, pretrain"):
        get_task("nosuite/x")
    with pytest.raises(ValueError, match="'lightning'.*lighting"):
        EnvConfig(perturbations={"lightning": 0.5})
    with pytest.raises(ValueError, match="strength 2"):
        EnvConfig(perturbations={"lighting": 2})
    with pytest.raises(ValueError, match="cameras"):
        EnvConfig(cameras=("frontview",))
    with pytest.raises(ValueError, match="EnvConfig has no field\\(s\\) \\['size'\\]"):
        EnvConfig.from_dict({"size": 64})
    cfg = EnvConfig(image_size=32, cameras=("agentview",), perturbations={"lighting": 0.3})
    assert EnvConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg


def test_render_backend_respects_user_choice_and_names_packages(monkeypatch):
    monkeypatch.delenv("PYOPENGL_PLATFORM", raising=False)   # restored after the test
    monkeypatch.setenv("MUJOCO_GL", "osmesa")
    assert render_backend.select_backend() == "osmesa"
    monkeypatch.delenv("MUJOCO_GL")
    monkeypatch.setattr(render_backend, "_loadable", lambda library: False)
    with pytest.raises(render_backend.RenderBackendError, match="libegl1 libgl1-mesa-dri libosmesa6"):
        render_backend.select_backend()
    monkeypatch.setattr(render_backend, "_loadable", lambda library: library == "OSMesa")
    assert render_backend.select_backend() == "osmesa"


def test_bench_prints_json_last(capsys):
    assert sim_bench.main(["--episodes-per-task", "1", "--suites", "goal", "--throughput-episodes", "1",
                           "--perturbations", "all", "--json"]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    report = json.loads(out[-1])
    assert report["perturbed"]["all"]["goal"]["tasks"] == 10 and "goal under all: expert success mean" in out[-2]
    assert report["suites"]["goal"]["tasks"] == 10
    assert report["suites"]["goal"]["min_task_success"] == 1.0
    for key in ("control_steps_per_s_physics", "control_steps_per_s_2cam_64px", "ms_per_render_64px", "demos_per_s",
                "ms_per_point_cloud_512_64px"):
        assert report[key] > 0
    assert set(report["rate_vs_spatial"]) == {"spatial", "goal"} and report["rate_vs_spatial"]["spatial"] == 1.0
    for suite in ("spatial", "goal"):   # a suite's slowest task is no faster than the suite over all its tasks
        assert 0 < report["slowest_task_vs_spatial"][suite] <= report["rate_vs_spatial"][suite]
    assert sim_bench.main(["--suites", "goal,nosuch"]) == 2 and "unknown suite(s) ['nosuch']" in capsys.readouterr().err


def test_distractors_leave_the_tasks_own_layout_as_it_is():
    plain, crowded = make_env(SHORT_TASK), make_env(SHORT_TASK, EnvConfig(perturbations={"distractors": 1.0}))
    plain.reset(seed=4), crowded.reset(seed=4)
    for name in plain.object_names:   # the same draws (a solver with more bodies settles them a hair apart)
        np.testing.assert_allclose(plain.object_pos(name), crowded.object_pos(name), atol=1e-4, err_msg=name)
    np.testing.assert_allclose(plain.observe()["ee_states"], crowded.observe()["ee_states"], atol=1e-4)
