"""Demonstration files: collection through the real entry point, the reader, LIBERO's layout, bad files."""
import dataclasses
import json
import time

import h5py
import numpy as np
import pytest

from vlaos_core.data.collect import noop_mask
from vlaos_core.data.demos import DemoFile, DemoFormatError


def write_libero_file(path, T=6, size=8, n_demos=2, instruction="turn on the stove",
                      task_file="libero_10/KITCHEN_SCENE3_turn_on_the_stove.bddl", follow_ee=False):
    """A small file in the layout of a real LIBERO hdf5 (robosuite frames are stored rotated by 180 degrees):
    7-D actions, ee_states [pos, axis-angle], a finger pair, joints; the instruction only in problem_info; no
    planning annotations. follow_ee: the actions are the deltas of a smooth end-effector path (signal in all
    7 dimensions, for training), otherwise noise."""
    rng = np.random.default_rng(0)
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        data.attrs.update({"env_name": "Libero_Tabletop_Manipulation", "num_demos": n_demos, "total": n_demos * T,
                           "bddl_file_name": f"libero/bddl_files/{task_file}",
                           "problem_info": json.dumps({"language_instruction": instruction,
                                                       "problem_name": "libero_kitchen_tabletop_manipulation"}),
                           "env_args": json.dumps({"type": 1, "env_name": "Libero_Tabletop_Manipulation"})})
        for i in range(n_demos):
            demo = data.create_group(f"demo_{i}")
            demo.attrs.update({"num_samples": T, "model_file": "<mujoco/>", "init_state": np.zeros(10)})
            if follow_ee:
                ee = np.cumsum(rng.uniform(-0.05, 0.05, (T, 6)), axis=0)
                gripper = np.where(np.arange(T) < T // 2, -1.0, 1.0)
                demo["actions"] = np.concatenate([np.clip(np.diff(ee, axis=0, append=ee[-1:]) * 20, -1, 1),
                                                  gripper[:, None]], axis=1)
                fingers = np.stack([0.04 - 0.003 * gripper, -0.04 + 0.003 * gripper], axis=1)
            else:
                ee, fingers = rng.normal(size=(T, 6)), rng.normal(size=(T, 2))
                demo["actions"] = rng.uniform(-1, 1, (T, 7))
            demo["states"] = rng.normal(size=(T, 10))
            demo["robot_states"] = rng.normal(size=(T, 9))
            demo["rewards"] = np.r_[np.zeros(T - 1), 1.0]
            demo["dones"] = np.r_[np.zeros(T - 1), 1].astype(np.uint8)
            obs = demo.create_group("obs")
            obs["agentview_rgb"] = rng.integers(0, 255, (T, size, size, 3), dtype=np.uint8)
            obs["eye_in_hand_rgb"] = rng.integers(0, 255, (T, size, size, 3), dtype=np.uint8)
            obs["ee_states"] = ee
            obs["ee_pos"], obs["ee_ori"] = ee[:, :3], ee[:, 3:]
            obs["gripper_states"] = fingers
            obs["joint_states"] = rng.normal(size=(T, 7))
    return path


def test_libero_layout_opens_and_yields_obs_and_actions(tmp_path):
    path = tmp_path / "libero_10_demo.hdf5"
    write_libero_file(path)
    with DemoFile(path) as demos:
        assert demos.is_libero and demos.demo_names == ["demo_0", "demo_1"] and len(demos) == 2
        assert demos.instruction("demo_1") == "turn on the stove"
        assert demos.task("demo_0") == "KITCHEN_SCENE3_turn_on_the_stove"
        demo = demos.demo("demo_1")
        with h5py.File(path, "r") as raw:
            stored = raw["data/demo_1/obs/agentview_rgb"][()]
            np.testing.assert_array_equal(demo["actions"], raw["data/demo_1/actions"][()])
        assert demo["actions"].shape == (6, 7) and demo["obs"]["joint_states"].shape == (6, 7)
        np.testing.assert_array_equal(demo["obs"]["agentview_rgb"], stored[:, ::-1, ::-1])  # upright
        assert demo["rewards"][-1] == 1.0 and "robot_states" in demo
    with DemoFile(path, upright=False) as demos:
        np.testing.assert_array_equal(demos.demo("demo_1")["obs"]["agentview_rgb"], stored)


def test_corrupt_and_foreign_files_give_clear_errors(tmp_path):
    truncated = tmp_path / "truncated.hdf5"
    write_libero_file(tmp_path / "whole.hdf5", T=40, size=32)
    truncated.write_bytes((tmp_path / "whole.hdf5").read_bytes()[:5000])
    with pytest.raises(DemoFormatError, match="truncated.hdf5: not a readable HDF5 file"):
        DemoFile(truncated)
    text = tmp_path / "notes.hdf5"
    text.write_text("not hdf5 at all")
    with pytest.raises(DemoFormatError, match="not a readable HDF5 file"):
        DemoFile(text)
    foreign = tmp_path / "foreign.h5"
    with h5py.File(foreign, "w") as f:
        f["weights"] = np.zeros(3)
    with pytest.raises(DemoFormatError, match=r"foreign HDF5 file, no /data group \(top-level keys: \['weights'\]\)"):
        DemoFile(foreign)
    with pytest.raises(FileNotFoundError, match="does not exist"):
        DemoFile(tmp_path / "absent.hdf5")


def test_missing_keys_and_wrong_shapes_are_named(tmp_path):
    path = tmp_path / "broken.hdf5"
    write_libero_file(path)
    with h5py.File(path, "r+") as f:
        del f["data/demo_0/obs/eye_in_hand_rgb"]
        del f["data/demo_1/actions"]
        f["data/demo_1/actions"] = np.zeros((6, 4))
    with DemoFile(path) as demos:
        with pytest.raises(DemoFormatError,
                           match=r"/data/demo_0/obs/eye_in_hand_rgb is missing \(expected by the LIBERO"):
            demos.demo("demo_0")
        with pytest.raises(DemoFormatError, match=r"/data/demo_1/actions has shape \[6, 4\].*expected shape \[T, 7\]"):
            demos.demo("demo_1")
        with pytest.raises(DemoFormatError, match="no demo 'demo_7'"):
            demos.demo("demo_7")


def test_noop_mask_marks_still_steps_with_unchanged_gripper():
    actions = np.array([[0, 0, 0, 0, -1],       # first step: always kept
                        [0.2, 0, 0, 0, -1],
                        [0, 0, 0, 0, -1],       # no-op
                        [0, 0, 0, 0, 1],        # gripper closes: kept
                        [0, 0, 0, 0, 1],        # no-op (waiting)
                        [0, 0, 5e-5, 0, 1],     # below tolerance: no-op
                        [0, 0, 0, 0, 1]],       # last step: kept (it carries the success)
                       dtype=np.float32)
    assert noop_mask(actions).tolist() == [False, False, True, False, True, True, False]


# ----------------------------------------------------------------------------- collection (real sim)

@pytest.fixture(scope="module")
def two_task_file(tmp_path_factory):
    from vlaos_core.data.collect import collect
    from vlaos_core.sim import EnvConfig, get_suite
    out = tmp_path_factory.mktemp("demos") / "spatial.hdf5"
    tasks = [t.name for t in get_suite("spatial")[:2]]
    summary = collect("spatial", 1, out, seed=5, config=EnvConfig(image_size=32), progress=False, tasks=tasks)
    return out, tasks, summary


def test_collect_writes_the_contract_layout(two_task_file):
    from vlaos_core.sim import get_task
    out, tasks, summary = two_task_file
    assert summary["num_demos"] == 2 and summary["failed_dropped"] == 0 and summary["bytes_per_demo"] > 0
    assert not out.with_name(f".{out.name}.parts").exists()
    with DemoFile(out) as demos:
        assert not demos.is_libero and demos.demo_names == ["demo_0", "demo_1"]
        attrs = demos.attrs
        assert attrs["format"] == "vlaos-kit/1" and attrs["tasks"] == tasks and attrs["num_demos"] == 2
        assert attrs["env_args"]["image_size"] == 32 and demos.env_config.image_size == 32
        assert attrs["problem_info"]["language_instruction"] == get_task(tasks[0]).instruction
        total = 0
        for name, task in zip(demos.demo_names, tasks):
            demo = demos.demo(name)
            T = len(demo["actions"])
            total += T
            assert demos.task(name) == task and demos.seed(name) == 5
            assert demos.instruction(name) == get_task(task).instruction
            assert demo["obs"]["agentview_rgb"].shape == (T, 32, 32, 3)
            assert demo["obs"]["eye_in_hand_rgb"].dtype == np.uint8
            assert demo["dones"].tolist() == [0] * (T - 1) + [1] and demo["rewards"][-1] == 1.0
            assert demo["subtask_index"][0] == 0 and demo["subtask_index"][-1] == len(get_task(task).plan) - 1
            assert not noop_mask(demo["actions"]).any()
            assert np.abs(demo["actions"]).max() <= 1.0
            np.testing.assert_allclose(demo["obs"]["ee_states"][:, :3], demo["obs"]["ee_pos"])
            ann = demos.annotations(name)
            assert len(ann["language"]) == T and ann["affordance_mask"].shape == (T, 16, 16)
            assert ann["P"] == 16 and ann["image_size"] == 32
        assert attrs["total"] == total == summary["total_steps"]


def test_saved_states_restore_the_recorded_frames(two_task_file):
    from vlaos_core.sim import get_task, make_env
    out, tasks, _ = two_task_file
    with DemoFile(out) as demos:
        demo = demos.demo("demo_1")
        env = make_env(get_task(demos.task("demo_1")), demos.env_config)
        env.reset(seed=demos.seed("demo_1"))
        t = len(demo["actions"]) // 2
        env.set_state(demo["states"][t])
        np.testing.assert_array_equal(env.observe()["agentview_rgb"], demo["obs"]["agentview_rgb"][t])


def test_collection_is_deterministic(two_task_file, tmp_path):
    from vlaos_core.data.collect import collect
    from vlaos_core.sim import EnvConfig
    out, tasks, _ = two_task_file
    again = tmp_path / "again.hdf5"
    collect("spatial", 1, again, seed=5, config=EnvConfig(image_size=32), progress=False, tasks=tasks[1:])
    with DemoFile(out) as first, DemoFile(again) as second:
        a, b = first.demo("demo_1"), second.demo("demo_0")
        for key in ("actions", "abs_actions", "states", "subtask_index"):
            np.testing.assert_array_equal(a[key], b[key])
        for key in a["obs"]:
            np.testing.assert_array_equal(a["obs"][key], b["obs"][key])
        assert first.annotations("demo_1")["language"] == second.annotations("demo_0")["language"]


def test_dart_noise_moves_the_states_and_keeps_the_experts_corrective_labels():
    from vlaos_core.data.collect import record_demo
    from vlaos_core.sim import EnvConfig, ScriptedExpert, get_suite, make_env

    env = make_env(get_suite("goal")[0], EnvConfig(image_size=32))
    expert = ScriptedExpert(env)
    seed = next(s for s in range(10) if record_demo(env, expert, seed=s, noise=0.2) is not None)
    clean, noisy = record_demo(env, expert, seed=seed), record_demo(env, expert, seed=seed, noise=0.2)
    assert record_demo(env, expert, seed=seed, noise=0.2)["states"].tolist() == noisy["states"].tolist()  # seeded
    env.close()
    n = min(len(clean["actions"]), len(noisy["actions"]))
    assert not np.allclose(clean["obs"]["ee_states"][:n], noisy["obs"]["ee_states"][:n], atol=1e-3)
    # states[:, 3:7] is the controller target a step starts from; abs_actions the target the expert's own
    # (labelled) action aims at. Without noise the next step starts where the label aimed; with noise the
    # executed action differs from the label on some steps, so it does not.
    def label_misses(demo):
        return np.abs(demo["states"][1:, 3:7] - demo["abs_actions"][:-1, :4]).max(axis=1) > 1e-6
    assert not label_misses(clean).any()
    assert 0.05 < label_misses(noisy).mean() < 0.5     # NOISE_PROBABILITY of the steps, about


def test_collect_drops_failed_demos(tmp_path):
    from vlaos_core.data.collect import collect
    from vlaos_core.sim import EnvConfig, get_suite
    solvable = get_suite("spatial")[0]
    hopeless = dataclasses.replace(get_suite("spatial")[1], max_steps=3)  # no expert finishes in 3 steps
    out = tmp_path / "mixed.hdf5"
    config = EnvConfig(image_size=32)
    summary = collect("spatial", 2, out, config=config, annotate=False, progress=False, tasks=[solvable, hopeless])
    assert summary["num_demos"] == 2 and summary["failed_dropped"] == 4  # 2 x 2 tries on the hopeless task
    assert [s["demos"] for s in summary["per_task"]] == [2, 0]
    with DemoFile(out) as demos:
        assert {demos.task(n) for n in demos.demo_names} == {solvable.name}
        assert not demos.has_annotations("demo_0")
        with pytest.raises(DemoFormatError, match="has no annotations; run `python -m vlaos_core annotate"):
            demos.annotations("demo_0")


def test_a_killed_collection_resumes_from_its_finished_tasks(tmp_path, monkeypatch):
    import vlaos_core.data.collect as collect_module
    from vlaos_core.data.collect import collect
    from vlaos_core.sim import EnvConfig, get_suite
    tasks = get_suite("spatial")[:2]
    out, config = tmp_path / "killed.hdf5", EnvConfig(image_size=32)
    record, recorded = collect_module.record_demo, []

    def killed_on_second_task(env, expert, seed, noop_tol, noise):
        if env.task.name == tasks[1].name:
            raise KeyboardInterrupt  # what Ctrl-C or a kill during the second task looks like
        recorded.append(env.task.name)
        return record(env, expert, seed, noop_tol, noise)

    monkeypatch.setattr(collect_module, "record_demo", killed_on_second_task)
    with pytest.raises(KeyboardInterrupt):
        collect("spatial", 1, out, config=config, annotate=False, progress=False, tasks=tasks)
    assert not out.exists()
    parts = out.with_name(f".{out.name}.parts")
    assert [p.name for p in parts.iterdir()] == ["000.hdf5"]  # the finished task, no half-written temp file

    recorded.clear()
    monkeypatch.setattr(collect_module, "record_demo", lambda *a: recorded.append(a[0].task.name) or record(*a))
    summary = collect("spatial", 1, out, config=config, annotate=False, progress=False, tasks=tasks)
    assert recorded == [tasks[1].name] and summary["num_demos"] == 2 and not parts.exists()


def test_annotate_command_adds_annotations_atomically(tmp_path):
    from vlaos_core.__main__ import main
    from vlaos_core.sim import get_suite
    out = tmp_path / "plain.hdf5"
    assert main(["collect", "--suite", "spatial", "--demos-per-task", "1", "--out", str(out), "--image-size", "32",
                 "--tasks", get_suite("spatial")[0].name, "--no-annotate", "--no-progress"]) == 0
    assert main(["annotate", str(out), "--P", "8", "--K", "3", "--no-progress"]) == 0
    with DemoFile(out) as demos:
        ann = demos.annotations("demo_0")
        assert ann["P"] == 8 and ann["K"] == 3 and ann["affordance_mask"].shape[1:] == (8, 8)
    assert main(["annotate", str(out), "--P", "5"]) == 2          # P must divide 32: a clear error, file intact
    with DemoFile(out) as demos:
        assert demos.annotations("demo_0")["P"] == 8
    assert [p.name for p in tmp_path.iterdir()] == ["plain.hdf5"]  # no temp files left behind


# ----------------------------------------------------------------------------- bad data and existing files

def test_non_finite_values_and_out_of_range_actions_are_refused_by_demo_and_key(tmp_path):
    path = tmp_path / "libero.hdf5"
    write_libero_file(path)
    with h5py.File(path, "r+") as f:
        f["data/demo_0/actions"][2, 1] = np.nan       # as bytes overwritten in place would leave it
        f["data/demo_1/obs/ee_states"][4, 0] = np.inf
    with DemoFile(path) as demos:
        with pytest.raises(DemoFormatError, match=r"libero.hdf5: demo_0/actions has non-finite values at 1 step\(s\), "
                                                  r"the first at step 2; expected finite numbers"):
            demos.demo("demo_0")
        with pytest.raises(DemoFormatError, match=r"demo_1/obs/ee_states has non-finite values .* at step 4"):
            demos.demo("demo_1")
    with h5py.File(path, "r+") as f:
        f["data/demo_0/actions"][2, 1] = 1.5
    with DemoFile(path) as demos, pytest.raises(DemoFormatError, match=r"demo_0/actions at step 2 is \[.*1\.5.*\]; "
                                                                         r"expected every action in the declared "
                                                                         r"range \[-1, 1\]"):
        demos.demo("demo_0")


def collect_cli(out, *extra):
    from vlaos_core.__main__ import main
    from vlaos_core.sim import get_suite
    return main(["collect", "--suite", "spatial", "--demos-per-task", "1", "--out", str(out), "--tasks",
                 get_suite("spatial")[0].name, "--no-annotate", "--no-progress", *extra])


def test_collect_onto_an_existing_file_reuses_it_or_refuses_unless_overwrite(tmp_path, capsys):
    out = tmp_path / "demos.hdf5"
    assert collect_cli(out, "--image-size", "32") == 0
    assert json.loads(capsys.readouterr().out)["reused"] is False
    with DemoFile(out) as demos:
        assert demos.action_range == (-1.0, 1.0) and demos.attrs["num_demos"] == 1
    written = out.read_bytes()

    assert collect_cli(out, "--image-size", "32") == 0             # the same settings: reused, not rewritten
    captured = capsys.readouterr()
    assert json.loads(captured.out)["reused"] is True and "reusing it" in captured.err
    assert out.read_bytes() == written

    assert collect_cli(out, "--image-size", "48", "--seed", "3") == 2   # other settings: refused, file intact
    err = capsys.readouterr().err.strip()
    assert err == (f"error: --out {out} exists and was collected with other settings (env.image_size: 32 -> 48; "
                   "seed: 0 -> 3); use another --out, or --overwrite to replace it")
    assert out.read_bytes() == written and sorted(p.name for p in tmp_path.iterdir()) == ["demos.hdf5"]

    foreign = tmp_path / "foreign.hdf5"
    foreign.write_bytes(b"my notes")
    assert collect_cli(foreign, "--image-size", "32") == 2
    assert "foreign.hdf5 exists and is not a readable HDF5 file" in capsys.readouterr().err
    assert foreign.read_bytes() == b"my notes"

    assert collect_cli(out, "--image-size", "48", "--overwrite") == 0
    with DemoFile(out) as demos:
        assert demos.env_config.image_size == 48


def test_collect_checks_its_output_path_before_collecting(tmp_path, capsys):
    folder = tmp_path / "a_folder"
    folder.mkdir()
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    for out, message in [(folder, f"--out {folder} is a folder; expected a file path"),
                         ("/proc/x/demos.hdf5", "--out /proc/x/demos.hdf5: cannot write in /proc"),
                         (blocker / "demos.hdf5",
                          f"--out {blocker}/demos.hdf5: {blocker} is a file; expected a folder")]:
        start = time.perf_counter()
        assert collect_cli(out) == 2
        err = capsys.readouterr().err
        assert err.startswith(f"error: {message}") and err.count("\n") == 1
        assert time.perf_counter() - start < 5                     # refused before any demo was collected
    assert list(folder.iterdir()) == [] and sorted(p.name for p in tmp_path.iterdir()) == ["a_file", "a_folder"]
