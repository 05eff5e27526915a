"""The results store: spec hashing, record round-trips, atomic writes, cache hits, problem reporting,
and an experiment killed mid-way (a real subprocess, SIGKILL) that resumes without rerunning finished runs."""
import dataclasses
import json
import os
import re
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from vlaos_core.experiment.profiles import UnknownProfileError, get_profile
from vlaos_core.experiment.results import (
    MissingRecordsError,
    RecordError,
    ResultRecord,
    ResultStore,
    ResultsWarning,
    TaskResult,
    run_experiment,
)
from vlaos_core.spec import SCHEMA_VERSION, ConfigError, RunSpec

REPO = Path(__file__).resolve().parents[1]


def make_record(spec: RunSpec, successes=(8, 3), **fields) -> ResultRecord:
    tasks = [TaskResult(f"{spec.suite}/task{i}", 10, k, {"dcs": 0.5}) for i, k in enumerate(successes)]
    defaults = dict(profile="test", phase_seconds={"train": 2.0, "eval": 1.0}, steps_trained=spec.train_steps,
                    seconds_per_step=0.05, latency_ms=12.0, planning_ms=3.0, metrics={"fwt": 0.4},
                    commit="test", machine={"test": True})
    return ResultRecord(spec, tasks, **{**defaults, **fields})


def spec(**fields) -> RunSpec:
    return RunSpec(**{"suite": "long", "paradigm": "I-E", "plans": ("L", "IF"), "train_steps": 10, **fields})


# ---- RunSpec -----------------------------------------------------------------------------------------

def test_config_hash_is_stable_over_dict_order_and_canonical_plans():
    a = spec(plans="IF+L", extra={"train": {"lr": 1e-3, "ema": 0.9}, "image_tokenizer_steps": 64})
    b = spec(plans=["L", "IF"], extra={"image_tokenizer_steps": 64, "train": {"ema": 0.9, "lr": 1e-3}})
    assert a.plans == ("L", "IF") and a == b and a.config_hash() == b.config_hash() and len({a, b}) == 1
    assert re.fullmatch(r"[0-9a-f]{16}", a.config_hash())
    assert spec(seed=1).config_hash() != a.config_hash()
    assert spec(data_fraction=1).config_hash() == spec(data_fraction=1.0).config_hash()
    assert RunSpec.from_dict(json.loads(json.dumps(a.to_dict()))) == a
    assert a.label() == "long I-E L+IF S seed0"


@pytest.mark.parametrize("fields,match", [
    (dict(paradigm="I"), r"RunSpec.paradigm='I': expected one of \('A',"),
    (dict(paradigm="A"), "plans must be empty"),
    (dict(plans=()), "needs at least one planning representation"),
    (dict(plans=("L", "X")), "unknown planning representation"),
    (dict(plans=("L", "L")), "twice"),
    (dict(size="XL"), "RunSpec.size='XL': expected one of"),
    (dict(action_loss="mse"), "RunSpec.action_loss='mse': expected one of"),
    (dict(data_fraction=0), r"RunSpec.data_fraction=0: expected a number in \(0, 1\]"),
    (dict(seed=True), "RunSpec.seed=True: expected an integer >= 0"),
    (dict(train_steps=0), "RunSpec.train_steps=0: expected an integer >= 1"),
    (dict(suite=""), "RunSpec.suite='': expected a non-empty string"),
    (dict(protocol="lifelong"), "RunSpec.protocol='lifelong': expected one of"),
    (dict(extra={"fn": print}), r"extra: RunSettings has no field\(s\) \['fn'\]"),
    (dict(extra={"train": {"fn": print}}), "JSON-serialisable"),
    (dict(perturbations={"lighting": float("nan")}), "JSON-serialisable"),
    (dict(paradigm="A", plans=(), planning_pretrain=True), "planning_pretrain"),
])
def test_bad_specs_name_the_field(fields, match):
    with pytest.raises(ConfigError, match=match):
        spec(**fields)


def test_from_dict_rejects_unknown_and_missing_fields():
    with pytest.raises(ConfigError, match=r"RunSpec has no field\(s\) \['lr'\]"):
        RunSpec.from_dict({**spec().to_dict(), "lr": 1e-3})
    with pytest.raises(ConfigError, match=r"RunSpec is missing required field\(s\) \['paradigm'\]"):
        RunSpec.from_dict({"suite": "long"})


# ---- ResultRecord ------------------------------------------------------------------------------------

def test_record_round_trip_and_derived_values():
    record = make_record(spec())
    again = ResultRecord.from_dict(json.loads(json.dumps(record.to_dict())))
    assert again == record
    data = record.to_dict()
    assert data["schema_version"] == SCHEMA_VERSION and data["config_hash"] == spec().config_hash()
    assert data["training"]["cost_s"] == pytest.approx(10 * 0.05)
    assert data["tasks"][0]["ci_low"] == pytest.approx(0.4902, abs=1e-4)  # Wilson(8, 10)
    rows = record.rows()
    assert len(rows) == 2 and rows[0]["plans"] == "L+IF" and rows[0]["planning_share"] == pytest.approx(0.25)
    assert rows[1]["rate"] == 0.3 and rows[1]["dcs"] == 0.5 and rows[1]["fwt"] == 0.4


def test_record_defaults_fill_commit_machine_and_time(monkeypatch):
    record = ResultRecord(spec(), [TaskResult("long/t", 5, 1)], "test", {}, 10, 0.1)
    assert record.commit == "unknown" or re.fullmatch(r"[0-9a-f]{40}", record.commit)
    # a commit made while a sweep runs: its later records still name the commit of the code it imported
    monkeypatch.setattr(subprocess, "run", lambda *a, **k: subprocess.CompletedProcess(a, 0, "f" * 40 + "\n", ""))
    assert ResultRecord(spec(), [TaskResult("long/t", 5, 1)], "test", {}, 10, 0.1).commit == record.commit
    assert record.machine["cpu_count"] >= 1 and "platform" in record.machine and "torch" in record.machine
    assert re.match(r"\d{4}-\d\d-\d\dT", record.created)


@pytest.mark.parametrize("fields,match", [
    (dict(successes=(11,)), "successes <= episodes"),
    (dict(planning_ms=20.0), "must not exceed"),
    (dict(latency_ms=None), "must not exceed"),
    (dict(metrics={"rate": 0.1}), "clash"),
    (dict(metrics={"dcs": 0.1}), "clash"),
    (dict(metrics={"fwt": float("nan")}), "finite number"),
    (dict(phase_seconds={"train": -1.0}), ">= 0"),
    (dict(profile=""), "profile must be"),
    (dict(resolved_config={"dtype": object()}), "resolved_config must be JSON-serialisable"),
])
def test_bad_records_name_the_problem(fields, match):
    with pytest.raises(RecordError, match=match):
        make_record(spec(), **fields)


# ---- ResultStore -------------------------------------------------------------------------------------

def test_write_then_cache_hit(tmp_path):
    store = ResultStore(tmp_path / "runs")
    assert not store.has(spec())
    path = store.write(make_record(spec()))
    assert path == store.path_for(spec()) and path.name.endswith(f"-{spec().config_hash()}.json")
    assert store.has(spec()) and not store.has(spec(seed=1))
    assert store.load(spec()) == make_record(spec())


def test_write_is_atomic_when_replace_fails(tmp_path, monkeypatch):
    store = ResultStore(tmp_path)
    path = store.write(make_record(spec()))
    before = path.read_bytes()

    def broken_replace(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", broken_replace)
    with pytest.raises(OSError, match="disk full"):
        store.write(make_record(spec(), successes=(1, 1)))
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == [path.name]  # the temp file is gone too


def test_problems_are_reported_by_name_and_kept_out_of_the_table(tmp_path):
    store = ResultStore(tmp_path)
    good = store.write(make_record(spec()))
    truncated = store.write(make_record(spec(seed=1)))
    truncated.write_text(truncated.read_text()[:100])
    old = store.write(make_record(spec(seed=2)))
    old.write_text(json.dumps({**json.loads(old.read_text()), "schema_version": 0}))
    edited = store.write(make_record(spec(seed=3)))
    data = json.loads(edited.read_text())
    data["config"]["train_steps"] = 99999
    edited.write_text(json.dumps(data))
    (tmp_path / "copy.json").write_text(good.read_text())
    (tmp_path / "missing.json").write_text(json.dumps({"schema_version": SCHEMA_VERSION,
                                                       "config": spec(seed=4).to_dict()}))

    records, problems = store.load_all()
    assert [r.spec for r in records] == [spec()]
    reasons = dict(p.split(": ", 1) for p in problems)
    duplicate, kept = ("copy.json", good.name) if "copy.json" in reasons else (good.name, "copy.json")
    assert set(reasons) == {truncated.name, old.name, edited.name, duplicate, "missing.json"}
    assert "invalid JSON" in reasons[truncated.name]
    assert "schema_version 0" in reasons[old.name]
    assert "does not match" in reasons[edited.name]
    assert reasons[duplicate].startswith(f"same config as {kept}")
    assert "missing field 'tasks'" in reasons["missing.json"]
    assert not store.has(spec(seed=1)) and not store.has(spec(seed=2))

    with pytest.warns(ResultsWarning, match=re.escape(truncated.name)):
        table = store.table()
    assert len(table) == 2 and set(table["seed"]) == {0} and len(table.attrs["problems"]) == 5


def test_empty_store_gives_an_empty_table_with_columns(tmp_path):
    table = ResultStore(tmp_path / "nothing").table()
    assert table.empty and {"paradigm", "plans", "task", "rate"} <= set(table.columns)


def test_export_csv(tmp_path):
    store = ResultStore(tmp_path / "runs")
    store.write(make_record(spec()))
    path = store.export_csv(tmp_path / "figures" / "results.csv")
    lines = path.read_text().splitlines()
    assert len(lines) == 3 and "config_hash" in lines[0] and "long/task0" in lines[1]


# ---- run_experiment ----------------------------------------------------------------------------------

def test_run_experiment_runs_only_missing_specs_once(tmp_path):
    store, calls = ResultStore(tmp_path), []
    specs = [spec(seed=s) for s in (0, 1, 2)]
    store.write(make_record(specs[1]))

    def run_fn(s):
        calls.append(s.seed)
        return make_record(s, phase_seconds={"train": 1.0})

    records = run_experiment(specs + [specs[0]], run_fn, store, progress=False)
    assert calls == [0, 2]
    assert [r.spec.seed for r in records] == [0, 1, 2, 0]
    assert "total" in records[0].phase_seconds and "total" in store.load(specs[2]).phase_seconds
    assert run_experiment(specs, run_fn, store, progress=False) and calls == [0, 2]


def test_a_redraw_trains_nothing_and_names_the_specs_without_a_record(tmp_path):
    store, calls = ResultStore(tmp_path), []
    store.write(make_record(spec(seed=0)))

    def run_fn(s):
        calls.append(s.seed)
        return make_record(s)

    assert [r.spec.seed for r in run_experiment([spec(seed=0)], run_fn, store, progress=False,
                                                use_cache="only")] == [0]
    missing = [spec(seed=1), spec(seed=2, data_fraction=0.5)]
    with pytest.raises(MissingRecordsError, match="2 of 3 spec\\(s\\) have no usable record") as error:
        run_experiment([spec(seed=0), *missing], run_fn, store, progress=False, use_cache="only")
    assert all(store.path_for(s).name in str(error.value) for s in missing)
    assert calls == [] and not store.has(missing[0])
    for bad in ("sometimes", 0):
        with pytest.raises(ConfigError, match=f"use_cache={bad!r}: expected True, False or 'only'"):
            run_experiment([spec()], run_fn, store, progress=False, use_cache=bad)


def test_run_experiment_reruns_a_corrupt_record_by_name_and_on_request(tmp_path):
    store, calls = ResultStore(tmp_path), []

    def run_fn(s):
        calls.append(s.seed)
        return make_record(s)

    run_experiment([spec()], run_fn, store, progress=False)
    store.path_for(spec()).write_text("{not json")
    with pytest.warns(ResultsWarning, match="invalid JSON.*rerunning long I-E"):
        run_experiment([spec()], run_fn, store, progress=False)
    assert calls == [0, 0] and store.has(spec())
    run_experiment([spec()], run_fn, store, progress=False, use_cache=False)
    assert calls == [0, 0, 0] and store.load_all()[1] == []
    store.path_for(spec()).write_text("{not json")   # a redraw says missing, never rerunning, and names the record
    with pytest.warns(ResultsWarning, match="invalid JSON.*counted as missing") as caught, \
            pytest.raises(MissingRecordsError, match=re.escape(store.path_for(spec()).name)):
        run_experiment([spec()], run_fn, store, progress=False, use_cache="only")
    assert calls == [0, 0, 0] and not any("rerunning" in str(w.message) for w in caught)


def test_run_experiment_rejects_a_record_of_another_spec(tmp_path):
    with pytest.raises(RecordError, match="returned a record of long I-E L\\+IF S seed9"):
        run_experiment([spec()], lambda s: make_record(spec(seed=9)), ResultStore(tmp_path), progress=False)
    with pytest.raises(RecordError, match="expected a ResultRecord"):
        run_experiment([spec()], lambda s: {"rate": 1.0}, ResultStore(tmp_path), progress=False)
    with pytest.raises(ConfigError, match="expects RunSpecs"):
        run_experiment([{"suite": "long"}], make_record, ResultStore(tmp_path), progress=False)


EXPERIMENT = textwrap.dedent("""
    import sys, time
    from pathlib import Path
    from vlaos_core.experiment.results import ResultRecord, ResultStore, TaskResult, run_experiment
    from vlaos_core.spec import RunSpec

    root, log, hang_on = Path(sys.argv[1]), Path(sys.argv[2]), int(sys.argv[3])

    def run_fn(spec):
        with log.open("a") as f:
            f.write(f"{spec.seed}\\n")
        if spec.seed == hang_on:
            time.sleep(300)  # the test kills the process here, mid-experiment
        return ResultRecord(spec, [TaskResult("long/t", 4, spec.seed % 5)], "test", {"train": 0.1}, 1, 0.1,
                            commit="test", machine={})

    specs = [RunSpec("long", "A", seed=s, train_steps=1) for s in range(5)]
    run_experiment(specs, run_fn, ResultStore(root), progress=False)
""")


def test_experiment_killed_midway_resumes_where_it_stopped(tmp_path):
    script, log, root = tmp_path / "experiment.py", tmp_path / "calls.log", tmp_path / "runs"
    script.write_text(EXPERIMENT)
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen([sys.executable, str(script), str(root), str(log), "2"], env=env, cwd=REPO)
    try:
        deadline = time.monotonic() + 120
        while not (log.exists() and "2" in log.read_text().split()):
            assert proc.poll() is None, "the experiment exited before reaching the run it should hang in"
            assert time.monotonic() < deadline, "the experiment never reached its third run"
            time.sleep(0.05)
    finally:
        proc.kill()
        proc.wait()
    store = ResultStore(root)
    records, problems = store.load_all()
    assert sorted(r.spec.seed for r in records) == [0, 1] and problems == []

    log.unlink()
    subprocess.run([sys.executable, str(script), str(root), str(log), "-1"], env=env, cwd=REPO, check=True)
    assert log.read_text().split() == ["2", "3", "4"]  # finished runs were not repeated
    records, problems = store.load_all()
    assert sorted(r.spec.seed for r in records) == [0, 1, 2, 3, 4] and problems == []
    assert not [p for p in root.iterdir() if p.suffix != ".json"]  # no temp files left


# ---- profiles (they produce the RunSpecs an experiment is made of) --------------------------------------

def test_profiles_are_data_with_growing_budgets():
    smoke, quick, full = (get_profile(name) for name in ("smoke", "quick", "full"))
    for field in ("episodes_per_task", "train_steps"):
        assert getattr(smoke, field) < getattr(quick, field) < getattr(full, field), field
    assert smoke.demos_per_task < quick.demos_per_task <= full.demos_per_task == 50   # LIBERO's 50 per task
    assert len(full.seeds) >= 3 and len(quick.seeds) >= 3   # a success verdict needs three seeds (stats.py)
    assert set(quick.plan_sets) >= {"L", "V", "IF", "L+V+IF"} and len(full.plan_sets) == 7
    assert full.data_fractions == (0.1, 0.4, 0.7, 1.0) and full.model_sizes == ("S", "B", "M", "L")
    with pytest.raises(UnknownProfileError, match=r"unknown profile 'quik'; expected one of \['full', 'quick'"):
        get_profile("quik")
    with pytest.raises(ValueError, match=r"model_sizes \['XL'\] are not sizes; expected some of \('S', 'B'"):
        dataclasses.replace(quick, model_sizes=("S", "XL"))   # notebook 04's size grid
    with pytest.raises(ValueError, match=r"data_fractions must lie in \(0, 1\], got \(0.0, 1.0\)"):
        dataclasses.replace(quick, data_fractions=(0.0, 1.0))


def test_profile_grids_are_paired_run_specs():
    quick = get_profile("quick")
    grid = quick.representation_grid()
    assert len(grid) == len(quick.seeds) * (1 + 3 * len(quick.plan_sets) + 2)   # + the blind and oracle references
    assert len({s.config_hash() for s in grid}) == len(grid)
    assert {(s.paradigm, s.plans) for s in grid if s.seed == quick.seeds[0]} == \
        {(s.paradigm, s.plans) for s in grid if s.seed == quick.seeds[1]}
    assert all(s.suite == "long" and s.extra.to_dict() == quick.run_extra for s in grid)
    assert {s.train_steps for s in grid if s.paradigm not in ("blind", "oracle")} == {quick.train_steps}
    assert {s.train_steps for s in grid if s.paradigm in ("blind", "oracle")} == {quick.reference_steps}
    sanity = quick.sanity_grid()
    assert {(s.suite, s.paradigm) for s in sanity} == {(x, p) for x in quick.suites
                                                       for p in ("A", "DP", "blind", "oracle")}
    steps = {p: {s.train_steps for s in sanity if s.paradigm == p} for p in ("A", "DP", "blind")}
    assert steps == {"A": {quick.train_steps}, "DP": {quick.baseline_steps}, "blind": {quick.reference_steps}}
    assert [s.paradigm for s in sanity[:4]] == ["A", "DP", "A", "DP"]   # seed-major: a partial run stays paired
    one = quick.spec("goal", "H", "IF+L", seed=5, data_fraction=0.4, extra={"train": {"lr": 1e-3}})
    assert (one.plans, one.seed, one.data_fraction, one.extra.train) == (("L", "IF"), 5, 0.4, {"lr": 1e-3})
    assert (one.image_size, one.tasks_per_suite) == (quick.image_size, quick.tasks_per_suite)
    smoke_spec = get_profile("smoke").spec("long", "A")
    assert smoke_spec.config_hash() != quick.spec("long", "A").config_hash()
    continual = quick.continual_specs([("A", ()), ("I-I", "L")], replay=5)
    assert {(s.suite, s.tasks_per_suite, s.protocol) for s in continual} == \
        {(quick.continual_suite, quick.continual_tasks, "continual")} and len(continual) == 2 * len(quick.seeds)
    assert all(s.extra.continual.to_dict() == {"points": quick.continual_points, "replay": 5} for s in continual)
    assert get_profile("full").continual_suite == "long"   # the paper's LIBERO-Long
