"""`python -m vlaos_core eval`: a checkpoint trained by the real train CLI, evaluated on real episodes with
videos and a JSON report; the plans the policy exposes; the one-line errors."""
import json

import numpy as np
import pytest
import torch
from PIL import Image

from vlaos_core.__main__ import main
from vlaos_core.data.collect import collect
from vlaos_core.data.visual_plan import parse_visual_plan
from vlaos_core.experiment.run_folder import load_run
from vlaos_core.experiment.runner import EVAL_SEED
from vlaos_core.experiment.video import VIDEO_SIZE, draw_frame
from vlaos_core.sim import EnvConfig, get_task, make_env

TASKS = ("put_red_cube_in_bowl", "open_drawer")
IMAGE = 32
TINY_VLM = json.dumps({"n_layers": 1, "d_model": 32, "n_heads": 2, "n_kv_heads": 1, "mlp_hidden": 64,
                       "vit_dim": 32, "vit_layers": 1, "conv_dim": 32})


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """An I-E model with every plan (so the video draws all three), trained for 2 steps at 32 px."""
    root = tmp_path_factory.mktemp("eval")
    data = root / "goal.hdf5"
    collect("goal", 1, data, config=EnvConfig(image_size=IMAGE), progress=False,
            tasks=[f"goal/{name}" for name in TASKS])
    torch.set_num_threads(1)
    out = root / "run"
    assert main(["train", "--data", str(data), "--out", str(out), "--paradigm", "I-E", "--plan", "L,V,IF",
                 "--vlm", TINY_VLM, "--chunk", "4", "--steps", "2", "--batch-size", "4", "--warmup-steps", "1",
                 "--image-tokenizer-steps", "2", "--action-key", "abs_actions", "--ema", "0.9",
                 "--no-progress"]) == 0
    return out


def test_eval_reports_rates_with_intervals_and_writes_a_gif_per_task(run_dir, tmp_path, capsys):
    capsys.readouterr()
    videos = tmp_path / "videos"
    assert main(["eval", str(run_dir), "--suite", "goal", "--tasks", ",".join(TASKS), "--episodes", "2",
                 "--n-envs", "2", "--max-steps", "12", "--perturb", "lighting=0.5", "--video", str(videos),
                 "--json"]) == 0
    out = capsys.readouterr().out.splitlines()
    report = json.loads(out[-1])
    assert any("goal/open_drawer" in line and "/ 2" in line for line in out[:-1])   # the readable table
    assert list(report["tasks"]) == [f"goal/{name}" for name in TASKS]
    for row in [*report["tasks"].values(), report["overall"]]:
        low, high = row["ci"]
        assert 0 <= low <= row["rate"] <= high <= 1 and row["rate"] == row["successes"] / row["episodes"]
    assert [row["episodes"] for row in report["tasks"].values()] == [2, 2] and report["overall"]["episodes"] == 4
    assert report["step"] == 2 and report["run"] == str(run_dir)
    settings = report["settings"]
    assert settings["seed"] == EVAL_SEED and settings["perturbations"] == {"lighting": 0.5}
    assert (settings["paradigm"], settings["plans"], settings["max_steps"]) == ("I-E", ["L", "V", "IF"], 12)
    scale = round(VIDEO_SIZE / IMAGE)
    for name in TASKS:
        video = report["videos"][f"goal/{name}"]
        with Image.open(video["path"]) as gif:
            assert gif.n_frames == video["frames"] >= 5      # up to 12 steps, and the outcome frame
            assert gif.width == IMAGE * scale and gif.height > gif.width   # the caption below the frame
    assert sorted(p.name for p in videos.iterdir()) == [f"goal-{name}.gif" for name in sorted(TASKS)]


def test_eval_tells_every_episode_another_tasks_instruction(run_dir, capsys):
    capsys.readouterr()
    assert main(["eval", str(run_dir), "--suite", "goal", "--tasks", TASKS[0], "--episodes", "1", "--max-steps", "4",
                 "--instruction-from", TASKS[1], "--json"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert json.loads(out[-1])["settings"]["instruction_from"] == TASKS[1]
    assert f"every episode told {TASKS[1]}'s instruction" in out[0]
    assert main(["eval", str(run_dir), "--suite", "goal", "--tasks", TASKS[0], "--episodes", "1",
                 "--instruction-from", "fly_away"]) == 2
    assert "--tasks: unknown task 'fly_away' in suite 'goal'" in capsys.readouterr().err


def test_a_run_folder_loads_into_a_policy_that_exposes_its_plans(run_dir):
    run = load_run(run_dir)
    assert (run.model_cfg.paradigm, run.step) == ("I-E", 2)
    policy = run.policy()
    env = make_env(get_task(f"goal/{TASKS[0]}"), EnvConfig(image_size=IMAGE))
    try:
        obs = env.reset(seed=EVAL_SEED).observation
    finally:
        env.close()
    assert policy.last_plans() == {}                    # nothing predicted yet
    action = policy.select_action(obs, env.task.instruction)
    assert action.shape == (5,) and np.isfinite(action).all()
    plans = policy.last_plans()
    assert set(plans) == {"L", "V", "IF"} and isinstance(plans["L"], str)
    assert set(plans["V"]) == {"bboxes", "flow", "affordance"}
    assert plans["IF"].dtype == np.uint8 and plans["IF"].shape == (IMAGE, IMAGE, 3)


def test_bad_input_is_one_error_line_and_exit_2(run_dir, tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    good = [str(run_dir), "--suite", "goal", "--tasks", TASKS[0], "--episodes", "1"]
    cases = [([str(tmp_path / "empty"), *good[1:]], "is not a run folder: it has no checkpoint.pt, config.json, "
                                                    "tokenizer.json"),
             ([str(tmp_path / "absent"), *good[1:]], "is not a folder; expected a run folder"),
             ([*good[:2], "gaol", *good[3:]], "unknown suite 'gaol' (did you mean goal?); valid suites:"),
             ([*good[:4], "put_red_cube_in_bowl,fly_away", *good[5:]],
              "unknown task 'fly_away' in suite 'goal'; expected names among put_red_cube_in_bowl,"),
             ([*good[:-1], "0"], "--episodes 0: expected an integer >= 1"),
             ([*good, "--perturb", "fog"], "unknown perturbation 'fog'; expected 'none' or factors among"),
             ([*good, "--perturb", "lighting=2"], "strength '2' of 'lighting'; expected a number in [0, 1]"),
             ([*good[:3], *good[5:]], "name the tasks to evaluate: --tasks a,b (suite 'goal' has")]
    capsys.readouterr()
    for args, message in cases:
        assert main(["eval", *args]) == 2, args
        err = capsys.readouterr().err
        assert err.startswith("error: ") and message in err and err.count("\n") == 1, err


def test_a_video_frame_draws_each_plan_by_its_kind():
    """The visual plan drawn on the frame, the goal image as an inset, the language plan in the caption."""
    rgb = np.full((32, 32, 3), 90, dtype=np.uint8)
    visual = parse_visual_plan("VISUAL OBJECT BBOXES: red cube <loc_9><loc_18> VISUAL EE FLOW: <loc_3><loc_4> "
                               "VISUAL AFFORDANCE: <loc_10>", 8)
    goal = np.full((32, 32, 3), 250, dtype=np.uint8)
    plain = np.asarray(draw_frame(rgb, "pick up the cube", {}, 8, "step 1"))
    side = plain.shape[1]
    planned = {"V": np.asarray(draw_frame(rgb, "pick up the cube", {"V": visual}, 8, "step 1")),
               "IF": np.asarray(draw_frame(rgb, "pick up the cube", {"IF": goal}, 8, "step 1")),
               "L": np.asarray(draw_frame(rgb, "pick up the cube", {"L": "move left to the cube"}, 8, "step 1"))}
    image, caption = slice(0, side), slice(side, None)
    assert (planned["V"][image] != plain[image]).any() and (planned["V"][caption] == plain[caption]).all()
    inset = planned["IF"][4:side // 4, side - side // 4:side - 4]
    assert (inset == 250).all() and (planned["IF"][caption] == plain[caption]).all()
    assert (planned["L"][image] == plain[image]).all() and (planned["L"][caption] != plain[caption]).any()
