"""Parallel and cluster sweeps (run_specs / reproduce --jobs, --launcher): the same records as one process, a
killed sweep resumes with every spec run once, a failing spec is named while the others land, bad input is
refused."""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from vlaos_core.experiment.launch import Launcher, SweepError
from vlaos_core.experiment.profiles import get_profile
from vlaos_core.experiment.results import ResultStore
from vlaos_core.experiment.runner import run_specs
from vlaos_core.report import reproduce
from vlaos_core.spec import ConfigError

PROFILE = get_profile("smoke")
TINY = dict(train_steps=2, batch_size=4, demos_per_task=2, episodes_per_task=1, tasks_per_suite=1,
            eval_max_steps=10, image_size=32)
REPO = Path(__file__).resolve().parents[1]


def grid():
    """A, DP, I-I V and the H V that starts from it: the dependency run_specs orders by."""
    return [PROFILE.spec("spatial", paradigm, plans, **TINY)
            for paradigm, plans in (("A", ()), ("DP", ()), ("H", ("V",)), ("I-I", ("V",)))]


def summary(records):
    return {r.config_hash: ([(t.task, t.episodes, t.successes) for t in r.tasks], r.steps_trained) for r in records}


def test_two_workers_give_the_records_of_one_process(tmp_path):
    one, _ = run_specs(grid(), PROFILE, root=tmp_path / "one", progress=False, jobs=1)
    two, table = run_specs(grid(), PROFILE, root=tmp_path / "two", progress=False, jobs=2)
    assert summary(two) == summary(one)                                  # same config hashes, counts, steps
    assert [r.spec for r in two] == grid() and len(table) == len(grid())  # in spec order
    for a, b in zip(one, two):   # threads differ (2 vs 1 per worker): the losses agree to rounding
        assert b.metrics["train_loss"] == pytest.approx(a.metrics["train_loss"], rel=1e-3)
    h = next(r for r in two if r.spec.paradigm == "H")
    assert h.resolved_config["init"]["from_integrated"] == "spatial I-I V S seed0"   # the grid's own I-I run
    assert {r.resolved_config["threads"] for r in two} == {max(1, (os.cpu_count() or 1) // 2)}


def _record_files(root) -> dict[str, float]:
    results = Path(root) / "smoke" / "results"
    return {p.name: p.stat().st_mtime_ns for p in results.glob("*.json")} if results.is_dir() else {}


def test_a_killed_sweep_resumes_and_runs_every_spec_once(tmp_path):
    specs = [PROFILE.spec("spatial", "A", (), seed=seed, **TINY) for seed in range(3)]
    script = ("import sys; from vlaos_core.experiment.profiles import get_profile; "
              "from vlaos_core.experiment.runner import run_specs; from vlaos_core.spec import RunSpec; import json; "
              "specs = [RunSpec.from_dict(d) for d in json.loads(sys.argv[1])]; "
              "run_specs(specs, get_profile('smoke'), root=sys.argv[2], progress=False, jobs=2)")
    sweep = subprocess.Popen([sys.executable, "-c", script, json.dumps([s.to_dict() for s in specs]), str(tmp_path)],
                             cwd=REPO, start_new_session=True)
    try:
        deadline = time.time() + 300
        while not _record_files(tmp_path) and time.time() < deadline and sweep.poll() is None:
            time.sleep(0.2)
    finally:
        os.killpg(sweep.pid, signal.SIGKILL)   # the sweep and its workers, mid-way
        sweep.wait()
    before = _record_files(tmp_path)
    assert 1 <= len(before) < len(specs), "expected the kill to land after the first record, before the last"
    assert not list((tmp_path / "smoke" / "results").glob(".*.tmp")), "a half-written record was left"
    records, _ = run_specs(specs, PROFILE, root=tmp_path, progress=False, jobs=2)
    after = _record_files(tmp_path)
    assert len(after) == len(specs) and [r.spec for r in records] == specs
    assert all(after[name] == mtime for name, mtime in before.items())   # finished specs were not run again


def test_a_failing_spec_is_named_and_the_others_land(tmp_path):
    good = PROFILE.spec("spatial", "A", (), **TINY)
    bad = PROFILE.spec("spatial", "A", (), seed=1, **{**TINY, "tasks_per_suite": 11})   # spatial has 10
    with pytest.raises(SweepError,
                       match=r"(?s)1 of 2 run\(s\) failed.*spatial A S seed1: ConfigError: .*tasks_per_suite=11"):
        run_specs([good, bad], PROFILE, root=tmp_path, progress=False, jobs=2)
    store = ResultStore(tmp_path / "smoke" / "results")
    assert store.has(good) and not store.has(bad)


def test_bad_jobs_are_refused(tmp_path, capsys):
    with pytest.raises(ConfigError, match=r"jobs=0: expected a number of worker processes >= 1"):
        run_specs(grid()[:1], PROFILE, root=tmp_path, progress=False, jobs=0)
    assert reproduce.main(["--profile", "smoke", "--jobs", "0", "--runs", str(tmp_path)]) == 2
    assert "--jobs 0: expected a number of worker processes >= 1" in capsys.readouterr().err


def test_submitit_local_executor_runs_a_smoke_spec_end_to_end(tmp_path):
    spec = PROFILE.spec("spatial", "A", (), **TINY)
    here, _ = run_specs([spec], PROFILE, root=tmp_path / "here", progress=False)
    (job,), _ = run_specs([spec], PROFILE, root=tmp_path / "jobs", progress=False,
                          launcher={"kind": "local", "folder": str(tmp_path / "submitit")})
    assert summary([job]) == summary(here) and ResultStore(tmp_path / "jobs" / "smoke" / "results").has(spec)
    assert any((tmp_path / "submitit").rglob("*_log.err"))   # the job's own logs


def test_a_failed_cluster_job_is_named_with_its_log(tmp_path):
    good = PROFILE.spec("spatial", "A", (), **TINY)
    bad = PROFILE.spec("spatial", "A", (), seed=1, **{**TINY, "tasks_per_suite": 11})   # spatial has 10
    launcher = Launcher(kind="local", folder=str(tmp_path / "submitit"))
    with pytest.raises(SweepError, match=r"(?s)1 of 2 job\(s\) failed.*spatial A S seed1 \(job \d+, log .*_log.err\): "
                                         r"vlaos_core.config.ConfigError: .*tasks_per_suite=11"):
        run_specs([good, bad], PROFILE, root=tmp_path, progress=False, launcher=launcher)
    store = ResultStore(tmp_path / "smoke" / "results")
    assert store.has(good) and not store.has(bad)


def test_bad_devices_and_launchers_are_refused(tmp_path, capsys):
    with pytest.raises(ConfigError, match=r"Launcher.kind='pbs': expected one of \('slurm', 'local'\)"):
        Launcher(kind="pbs")
    with pytest.raises(ConfigError, match=r"device='tpu': expected 'auto', 'cpu', 'cuda' or 'cuda:N'"):
        run_specs(grid()[:1], PROFILE, root=tmp_path, progress=False, device="tpu")
    with pytest.raises(SystemExit):
        reproduce.main(["--profile", "smoke", "--launcher", "pbs", "--runs", str(tmp_path)])
    if not torch.cuda.is_available():
        with pytest.raises(ConfigError, match=r"device='cuda': CUDA is not available on this machine"):
            run_specs(grid()[:1], PROFILE, root=tmp_path, progress=False, device="cuda")
        assert reproduce.main(["--profile", "smoke", "--device", "cuda", "--runs", str(tmp_path)]) == 2
        assert "device='cuda': CUDA is not available on this machine" in capsys.readouterr().err


@pytest.mark.skipif(torch.cuda.is_available(), reason="on a GPU machine the check runs for real (minutes)")
def test_the_gpu_check_says_it_needs_a_gpu():
    done = subprocess.run([sys.executable, "scripts/gpu_check.py"], cwd=REPO, capture_output=True, text=True)
    assert done.returncode == 2
    assert json.loads(done.stdout.splitlines()[-1]) == {
        "cuda": False, "error": "CUDA is not available on this machine; this check needs a GPU"}
