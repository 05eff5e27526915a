"""The run function behind every notebook: a real spec end to end (demos, VLA training, closed-loop
evaluation, latency) at a tiny budget, the cache hit, resume after a run dies mid-training, early errors."""
import pytest
import torch

from vlaos_core import experiment
from vlaos_core import train as trainer
from vlaos_core.demos import DemoFile
from vlaos_core.experiment import EVAL_SEED, run_spec, run_specs
from vlaos_core.profiles import get_profile
from vlaos_core.results import ResultStore, RunSpec, SpecError
from vlaos_core.sim import get_suite

PROFILE = get_profile("smoke")
TINY = {"tasks_per_suite": 1, "eval_max_steps": 10, "image_size": 32}


def tiny_spec(paradigm="A", plans=(), **overrides) -> RunSpec:
    budget = dict(train_steps=2, batch_size=4, demos_per_task=2, episodes_per_task=1)
    extra = {**TINY, **overrides.pop("extra", {})}
    return PROFILE.spec("spatial", paradigm, plans, extra=extra, **{**budget, **overrides})


class TrainSpy:
    """The real train(), recording each TrainResult."""

    def __init__(self):
        self.results = []

    def __call__(self, model, dataset, cfg):
        result = trainer.train(model, dataset, cfg)
        self.results.append(result)
        return result


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    torch.set_num_threads(1)
    return tmp_path_factory.mktemp("runs")


@pytest.fixture(scope="module")
def finished(root):
    spec = tiny_spec("I-E", ("L",))
    records, table = run_specs([spec], PROFILE, root=root, progress=False)
    return spec, records, table


def test_a_spec_runs_end_to_end_into_a_valid_record(root, finished):
    spec, records, table = finished
    (record,) = records
    first_task = get_suite("spatial")[0].name
    assert [t.task for t in record.tasks] == [first_task] and record.tasks[0].episodes == 1
    assert record.steps_trained == 2 and record.seconds_per_step > 0 and record.profile == "smoke"
    assert {"data", "train", "eval", "total"} <= record.phase_seconds.keys()
    assert 0 < record.planning_ms < record.latency_ms   # I-E generates its language plan before acting
    assert {"train_loss", "train_action", "train_lang"} <= record.metrics.keys()
    resolved = record.resolved_config
    assert resolved["model"]["paradigm"] == "I-E" and resolved["model"]["image_size"] == 32
    assert resolved["train"]["steps"] == 2 and resolved["eval"]["max_steps"] == 10
    assert resolved["env"]["image_size"] == 32 and resolved["demos"]["tasks"] == [first_task]
    with DemoFile(resolved["demos"]["file"]) as demos:   # demo and evaluation episodes never share a seed
        assert max(demos.seed(name) for name in demos.demo_names) < EVAL_SEED == resolved["eval"]["seed"]
    assert (root / "smoke" / "runs" / spec.config_hash() / "checkpoint.pt").is_file()
    assert ResultStore(root / "smoke" / "results").load(spec).to_dict() == record.to_dict()
    assert len(table) == 1 and table.loc[0, "task"] == first_task and table.loc[0, "paradigm"] == "I-E"
    assert 0.0 <= table.loc[0, "subtask_rate"] <= 1.0


def test_a_finished_spec_is_a_cache_hit_and_use_cache_false_retrains(root, finished, monkeypatch):
    spec, (record,), _ = finished
    checkpoint = root / "smoke" / "runs" / spec.config_hash() / "checkpoint.pt"
    written = checkpoint.stat().st_mtime_ns
    spy = TrainSpy()
    monkeypatch.setattr(experiment, "train", spy)
    (again,), _ = run_specs([spec], "smoke", root=root, progress=False)
    assert spy.results == [] and checkpoint.stat().st_mtime_ns == written
    assert again.to_dict() == record.to_dict()

    (fresh,), _ = run_specs([spec], "smoke", root=root, use_cache=False, progress=False)
    assert [(r.start_step, r.step) for r in spy.results] == [(0, 2)]   # from scratch, not from the checkpoint
    assert fresh.created >= record.created and fresh.steps_trained == 2


def test_a_run_killed_mid_training_resumes_from_its_checkpoint(root, finished, monkeypatch):
    spec = tiny_spec(train_steps=4)   # ckpt_every = 1 at this budget
    save = trainer._save

    def save_then_die(path, model, optimizer, ema, position, *args):
        save(path, model, optimizer, ema, position, *args)
        if position.step == 2:
            raise RuntimeError("killed at step 2")

    monkeypatch.setattr(trainer, "_save", save_then_die)
    with pytest.raises(RuntimeError, match="killed at step 2"):
        run_specs([spec], PROFILE, root=root, progress=False)
    assert not ResultStore(root / "smoke" / "results").has(spec)

    monkeypatch.setattr(trainer, "_save", save)
    spy = TrainSpy()
    monkeypatch.setattr(experiment, "train", spy)
    monkeypatch.setattr("vlaos_core.demos.collect", lambda *a, **k: pytest.fail("the demos were collected again"))
    (record,), _ = run_specs([spec], PROFILE, root=root, progress=False)
    assert [(r.start_step, r.step) for r in spy.results] == [(2, 4)]
    assert record.steps_trained == 4 and ResultStore(root / "smoke" / "results").has(spec)


def test_bad_specs_fail_before_any_work(tmp_path):
    with pytest.raises(ValueError, match="unknown suite 'kitchen'.*valid suites: spatial"):
        run_spec(RunSpec(suite="kitchen", paradigm="A", extra=TINY), PROFILE, root=tmp_path)
    with pytest.raises(SpecError, match=r"unknown extra key\(s\) \['image_px'\]"):
        run_spec(tiny_spec(extra={"image_px": 32}), PROFILE, root=tmp_path)
    with pytest.raises(SpecError, match=r"tasks_per_suite'\] must be None or an integer in \[1, 10\]"):
        run_spec(tiny_spec(extra={"tasks_per_suite": 11}), PROFILE, root=tmp_path)
    with pytest.raises(SpecError, match=r"extra\['model'\] has field\(s\) \['paradigm'\]"):
        run_spec(tiny_spec(extra={"model": {"paradigm": "H"}}), PROFILE, root=tmp_path)
    with pytest.raises(SpecError, match="eval_perturbations='all' needs extra"):
        run_spec(tiny_spec(eval_perturbations="all"), PROFILE, root=tmp_path)
    assert list(tmp_path.iterdir()) == []


def test_the_dp_baseline_runs_through_the_same_path(root, finished):
    (record,), table = run_specs([tiny_spec("DP")], PROFILE, root=root, progress=False)
    assert record.resolved_config["model"]["paradigm"] == "DP" and record.steps_trained == 2
    assert record.planning_ms == 0.0 < record.latency_ms   # the baseline never plans
    assert table.loc[0, "paradigm"] == "DP" and table.loc[0, "episodes"] == 1
