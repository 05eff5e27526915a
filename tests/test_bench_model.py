"""`python -m vlaos_core bench model --json`: the report's shape and the facts it must show."""
import json

import pytest

from vlaos_core.__main__ import main as cli


def test_bench_model_json_report(capsys):
    variants = ["A", "I-I/V", "I-E/L", "H/IF"]
    rc = cli(["bench", "model", "--json", "--variants", ",".join(variants), "--train-steps", "1",
              "--infer-reps", "1", "--batch-size", "2", "--matmul-n", "256"])
    lines = capsys.readouterr().out.strip().splitlines()
    assert rc == 0
    report = json.loads(lines[-1])
    assert any("I-E/L" in line and "%" in line for line in lines[:-1])       # the readable table came first
    machine = report["machine"]
    assert machine["peak_gflops_fp32"] > 0 and machine["peak_gflops_bf16"] > 0
    assert list(report["variants"]) == variants and report["size"] == "S"
    for name, row in report["variants"].items():
        params = row["params"]
        parts = sum(v for k, v in params.items() if k not in ("total", "frozen"))
        assert parts == params["total"] and params["vlm"] > 0, name
        assert row["train_samples_per_s"] > 0 and row["train_gflop_per_step"] > 0 and row["train_gflops"] > 0
        assert 0 < row["train_fraction_of_peak_fp32"]
        assert row["infer_ms_per_chunk"] == pytest.approx(
            row["infer_backbone_ms"] + row["infer_planning_ms"] + row["infer_action_ms"])
    rows = report["variants"]
    assert rows["A"]["planning_share"] < 0.05 and rows["I-I/V"]["planning_share"] < 0.05   # they never plan
    assert rows["I-E/L"]["planning_share"] > 0.5        # autoregressive language planning dominates (Finding 10)
    assert rows["H/IF"]["params"]["frozen"] > 0 and "lowlevel" in rows["H/IF"]["params"]
    assert set(rows["I-E/L"]["head_ratio_to_vlm"]) == {"plan_lang", "action_head"}
    # the language plan costs more FLOPs per chunk than acting alone
    assert rows["I-E/L"]["infer_gflop_per_chunk"] > rows["A"]["infer_gflop_per_chunk"]


def test_bench_model_recipe_builds_what_the_profiles_train(capsys):
    from vlaos_core.experiment.profiles import RECIPE
    reports = {}
    for flags in ([], ["--recipe"]):
        assert cli(["bench", "model", "--json", "--variants", "A,I-I/V", "--train-steps", "1", "--infer-reps", "1",
                    "--batch-size", "2", "--matmul-n", "256"] + flags) == 0
        reports[bool(flags)] = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert reports[False]["model_settings"] == {} and reports[True]["model_settings"] == RECIPE["model"]
    # the recipe's keypoint encoder is part of every variant's VLM
    for name in ("A", "I-I/V"):
        assert reports[True]["variants"][name]["params"]["vlm"] > reports[False]["variants"][name]["params"]["vlm"]
    rows = reports[True]["variants"]
    assert rows["A"]["train_step_vs_A"] == 1.0
    ratio = rows["I-I/V"]["train_step_ms"] / rows["A"]["train_step_ms"]
    assert rows["I-I/V"]["train_step_vs_A"] == pytest.approx(ratio)


def test_bench_model_rejects_unknown_variants(capsys):
    with pytest.raises(SystemExit):
        cli(["bench", "model", "--variants", "A,I-X/L"])
    assert "I-X/L" in capsys.readouterr().err
