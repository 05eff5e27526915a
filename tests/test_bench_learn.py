"""`python -m vlaos_core bench learn` at a tiny budget: the real entry point, its outputs, resume and errors."""
import csv
import json

import pytest

from vlaos_core.bench import curves, learn, learn_config

TINY = ["--suite", "goal", "--tasks", "1", "--demos-per-task", "2", "--image-size", "32", "--evals", "2",
        "--episodes", "2", "--eval-max-steps", "8", "--n-envs", "2", "--probe-steps", "2"]


@pytest.fixture(scope="module")
def bench_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("learn")
    args = TINY + ["--budget-min", "0.04", "--root", str(root), "--out", str(root / "out"), "--json", "--compare",
                   '{"name": "plain", "batch_size": 4}',
                   '{"name": "shift+ema", "batch_size": 4, "data": {"shift": 2}, "train": {"ema": 0.9}, '
                   '"policy": {"execute": 4}}']
    return root, args


def test_bench_learn_writes_curves_csv_and_json(bench_run, capsys):
    root, args = bench_run
    assert learn.main(args) == 0
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    names = [c["name"] for c in report["configs"]]
    assert names == ["plain", "shift+ema"]
    for config in report["configs"]:
        assert len(config["checkpoints"]) == 2 and config["steps"] >= 2
        first, last = config["checkpoints"]
        assert first["step"] < last["step"] == config["steps"] and first["cpu_min"] < last["cpu_min"]
        assert all(c["episodes"] == 2 and c["low"] <= c["rate"] <= c["high"] for c in config["checkpoints"])
        assert config["samples_per_s"] > 0 and 0 < config["fraction_of_peak"] < 1.5
    rows = list(csv.DictReader((root / "out" / "learning.csv").open()))
    assert [(r["config"], r["point"]) for r in rows] == [("plain", "1"), ("plain", "2"), ("shift+ema", "1"),
                                                         ("shift+ema", "2")]
    assert (root / "out" / "learning_curves.png").stat().st_size > 10_000
    ablation = list(csv.DictReader((root / "out" / "ablation.csv").open()))
    assert [r["config"] for r in ablation] == names and ablation[0]["throughput_ratio"] == "1.0"
    assert ablation[1]["final_success"] == f"{report['configs'][1]['checkpoints'][-1]['successes']}/2"
    over_points = sum(c["successes"] for c in report["configs"][1]["checkpoints"])   # one task: all of them
    assert ablation[1]["success_by_task"] == f"put_red_cube_in_bowl {over_points}/4"
    saved = json.loads((root / "out" / "configs.json").read_text())
    assert saved["configs"][1]["data"] == {"shift": 2} and saved["bench"]["episodes"] == 2
    reread = learn_config.config_list([f"@{root / 'out' / 'configs.json'}"])
    assert reread[1] == learn_config.LearnConfig.parse(saved["configs"][1])


def test_a_rerun_keeps_finished_points(bench_run, capsys):
    root, args = bench_run
    progress = next((root / "learn").glob("*/progress.json"))
    before = progress.read_text()
    assert learn.main(args) == 0
    assert progress.read_text() == before   # nothing retrained or re-evaluated
    capsys.readouterr()


@pytest.mark.parametrize("extra, message", [
    (["--config", '{"name": "x", "learning_rate": 1}'], "LearnConfig has no field(s) ['learning_rate']"),
    (["--config", '{"name": "x", "policy": {"chunks": 2}}'], "policy={'chunks': 2}"),
    (["--config", '{"paradigm": "A"}'], "expected a JSON object with a 'name'"),
    (["--config", "{not json"], "is not JSON"),
    (["--config", '{"name": "x", "paradigm": "Z"}'], "paradigm='Z'"),
    (["--suite", "nosuch", "--config", '{"name": "x"}'], "nosuch"),
    (["--budget-min", "0", "--config", '{"name": "x"}'], "--budget-min=0.0"),
    (["--budget-min", "0.00001", "--config", '{"name": "x"}'], "fewer than one per evaluation point"),
])
def test_bad_configurations_and_budgets_get_one_clear_error(extra, message, tmp_path, capsys):
    args = TINY + ["--budget-min", "0.04", "--root", str(tmp_path), "--out", str(tmp_path / "out")] + extra
    assert learn.main(args) == 2
    err = capsys.readouterr().err
    last = err.strip().splitlines()[-1]     # after any progress lines (demos collected before timing a step)
    assert last.startswith("error: ") and message in last and "Traceback" not in err


def test_seeds_train_each_configuration_once_per_seed_and_pool_them(tmp_path, capsys):
    args = TINY + ["--budget-min", "0.02", "--root", str(tmp_path), "--out", str(tmp_path / "out"), "--json",
                   "--seeds", "0,1", "--config", '{"name": "plain", "batch_size": 4}']
    assert learn.main(args) == 0
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert report["seeds"] == [0, 1] and [c["seed"] for c in report["configs"]] == [0, 1]
    rows = list(csv.DictReader((tmp_path / "out" / "learning.csv").open()))
    assert [(r["seed"], r["point"]) for r in rows] == [("0", "1"), ("0", "2"), ("1", "1"), ("1", "2")]
    (row,) = list(csv.DictReader((tmp_path / "out" / "ablation.csv").open()))
    finals = [c["checkpoints"][-1]["successes"] for c in report["configs"]]
    assert row["seeds"] == "2" and row["final_success"] == f"{sum(finals)}/4"
    assert row["final_by_seed"] == " ".join(f"{n}/2" for n in finals)
    assert len(list((tmp_path / "learn").glob("*/progress.json"))) == 2   # one training folder per seed
    assert learn.main(args[:-4] + ["--seeds", "0,0"]) == 2
    assert "--seeds '0,0': expected distinct integers" in capsys.readouterr().err


def test_the_knee_is_the_first_point_at_ninety_percent_of_the_plateau():
    points = [{"step": s, "rate": r, "cpu_min": s / 100} for s, r in ((100, 0.2), (200, 0.5), (300, 0.62),
                                                                       (400, 0.7), (500, 0.6))]
    # plateau = mean of the two best (0.70, 0.62) = 0.66; 90% of it = 0.594: first reached at step 300
    assert curves.knee(points)["step"] == 300
    assert curves.knee(points, share=0.5)["step"] == 200
