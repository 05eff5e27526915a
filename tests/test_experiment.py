"""The run function behind every notebook: a real spec end to end (demos, VLA training, closed-loop
evaluation, latency) at a tiny budget, the cache hit, resume after a run dies mid-training, early errors."""
import dataclasses
import json
import time
from pathlib import Path

import pytest
import torch

from vlaos_core.data.demos import DemoFile
from vlaos_core.experiment import runner as experiment
from vlaos_core.experiment.profiles import get_profile
from vlaos_core.experiment.results import MissingRecordsError, ResultStore
from vlaos_core.experiment.runner import EVAL_SEED, run_spec, run_specs
from vlaos_core.sim import get_suite
from vlaos_core.spec import PARADIGM_PARTS, ConfigError, RunSpec
from vlaos_core.train import trainer

PROFILE = get_profile("smoke")
TINY = dict(tasks_per_suite=1, eval_max_steps=10, image_size=32)


def tiny_spec(paradigm="A", plans=(), **overrides) -> RunSpec:
    budget = dict(train_steps=2, batch_size=4, demos_per_task=2, episodes_per_task=1, **TINY)
    return PROFILE.spec("spatial", paradigm, plans, **{**budget, **overrides})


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
    # the record names its files relative to the runs root: a committed record names no machine's folders
    assert resolved["train"]["out_dir"] == f"smoke/runs/{spec.config_hash()}"
    assert resolved["demos"]["file"].startswith("data/") and not Path(resolved["demos"]["file"]).is_absolute()
    with DemoFile(root / resolved["demos"]["file"]) as demos:   # demo and evaluation episodes never share a seed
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


def test_a_records_demo_file_is_collected_again_the_same_where_runs_lacks_it(root, finished, tmp_path):
    spec, (record,), _ = finished   # a redraw from committed records has no runs/data: notebook 04 looks inside it
    again = experiment.spec_demo_file(spec, root=tmp_path, progress=False)
    assert again.parent == tmp_path / "data" and again.name == Path(record.resolved_config["demos"]["file"]).name
    with DemoFile(root / record.resolved_config["demos"]["file"]) as first, DemoFile(again) as second:
        assert first.demo_names == second.demo_names
        assert [first.seed(n) for n in first.demo_names] == [second.seed(n) for n in second.demo_names]
    written = again.stat().st_mtime_ns
    assert experiment.spec_demo_file(spec, root=tmp_path, progress=False) == again
    assert again.stat().st_mtime_ns == written   # reused, not collected twice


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
    # the demo file is reused: not one episode is recorded again
    monkeypatch.setattr("vlaos_core.data.collect.record_demo",
                        lambda *a, **k: pytest.fail("the demos were collected again"))
    (record,), _ = run_specs([spec], PROFILE, root=root, progress=False)
    assert [(r.start_step, r.step) for r in spy.results] == [(2, 4)]
    assert record.steps_trained == 4 and ResultStore(root / "smoke" / "results").has(spec)


def test_bad_specs_fail_before_any_work(tmp_path):
    with pytest.raises(ValueError, match="unknown suite 'kitchen'.*valid suites: spatial"):
        run_spec(RunSpec(suite="kitchen", paradigm="A", **TINY), PROFILE, root=tmp_path)
    with pytest.raises(ConfigError, match=r"extra: RunSettings has no field\(s\) \['image_px'\]; expected keys "
                                          r"among \['image_tokenizer_steps'"):
        tiny_spec(extra={"image_px": 32})
    with pytest.raises(ConfigError, match=r"tasks_per_suite=11: expected None or an integer in \[1, 10\]"):
        run_spec(tiny_spec(tasks_per_suite=11), PROFILE, root=tmp_path)
    with pytest.raises(ConfigError, match=r"RunSpec.image_size='32': expected an integer >= 8"):
        tiny_spec(image_size="32")
    with pytest.raises(ConfigError, match=r"extra\['model'\] has field\(s\) \['paradigm'\]"):
        run_spec(tiny_spec(extra={"model": {"paradigm": "H"}}), PROFILE, root=tmp_path)
    with pytest.raises(ConfigError, match=r"eval_perturbations='all' with perturbations=\{\}: expected a non-empty"):
        run_spec(tiny_spec(eval_perturbations="all"), PROFILE, root=tmp_path)
    with pytest.raises(ConfigError, match=r"eval_perturbations='none' with perturbations=\{'lighting': 0.5\}"):
        run_spec(tiny_spec(perturbations={"lighting": 0.5}), PROFILE, root=tmp_path)
    assert list(tmp_path.iterdir()) == []


def test_a_batch_the_data_cannot_fill_is_refused_by_name_and_writes_no_record(root):
    spec = tiny_spec(batch_size=10_000)   # e.g. notebook 04's size grid on too few pretrain demonstrations
    with pytest.raises(ValueError, match=r"the dataset has \d+ samples, fewer than one global batch "
                                         r"\(batch_size 10000 x 1 processes\); lower batch_size"):
        run_spec(spec, PROFILE, root=root, progress=False)
    assert not ResultStore(root / "smoke" / "results").has(spec)


def test_the_dp_baseline_runs_through_the_same_path(root, finished):
    (record,), table = run_specs([tiny_spec("DP")], PROFILE, root=root, progress=False)
    assert record.resolved_config["model"]["paradigm"] == "DP" and record.steps_trained == 2
    assert record.planning_ms == 0.0 < record.latency_ms   # the baseline never plans
    assert table.loc[0, "paradigm"] == "DP" and table.loc[0, "episodes"] == 1


class StateSpy:
    """The real train(), recording each model's state as training starts."""

    def __init__(self):
        self.started = []

    def __call__(self, model, dataset, cfg):
        self.started.append({k: v.clone() for k, v in model.state_dict().items()})
        return trainer.train(model, dataset, cfg)


def test_h_starts_from_the_trained_integrated_model_and_reuses_its_record(root, monkeypatch):
    spy = StateSpy()
    monkeypatch.setattr(experiment, "train", spy)
    h = tiny_spec("H", ("V",))
    source = tiny_spec(PARADIGM_PARTS["H"].starts_from, ("V",))
    assert experiment.source_spec(h) == source
    (record,), _ = run_specs([h], PROFILE, root=root, progress=False)
    store = ResultStore(root / "smoke" / "results")
    assert store.has(source), "the integrated source ran first and left its record"
    assert len(spy.started) == 2   # the source, then H
    checkpoint = root / "smoke" / "runs" / source.config_hash() / "checkpoint.pt"
    saved = torch.load(checkpoint, weights_only=False)
    trained = saved["ema"] if saved["ema"] is not None else saved["model"]   # the weights it was evaluated with
    h_start = spy.started[1]
    trunk = [k for k in trained if not k.startswith("action_head.")]
    assert trunk and all(torch.equal(h_start[f"high.{k}"], trained[k]) for k in trunk)
    assert record.resolved_config["init"] == {"from_integrated": source.label(),
                                              "checkpoint": str(checkpoint.relative_to(root))}
    # a second H run with the same source (another seed of H would differ) reuses the record: no retraining
    spy.started.clear()
    (again,), _ = run_specs([h], PROFILE, root=root, progress=False, use_cache=False)
    assert len(spy.started) == 1
    with pytest.raises(ConfigError, match=r"starts its high level from .*I-I.*: run both through run_specs"):
        run_spec(tiny_spec("H", ("V",), seed=1), PROFILE, root=root, progress=False)   # its source never ran


class StartSpy(StateSpy):
    """StateSpy that also records each TrainResult."""

    def __init__(self):
        super().__init__()
        self.results = []

    def __call__(self, model, dataset, cfg):
        result = super().__call__(model, dataset, cfg)
        self.results.append((cfg.out_dir, result.start_step, result.step))
        return result


def test_planning_pretraining_trains_the_planning_parts_once_and_both_paradigms_start_from_them(root, monkeypatch):
    spy = StartSpy()
    monkeypatch.setattr(experiment, "train", spy)
    extra = {"planning_pretrain": {"demos_per_task": 1, "steps": 3}}
    ii, h = (tiny_spec(p, ("V",), planning_pretrain=True, extra=extra) for p in ("I-I", "H"))
    (r_ii, r_h), _ = run_specs([ii, h], PROFILE, root=root, progress=False)
    (folder,) = [f for f in (root / "smoke" / "planning").iterdir() if f.is_dir()]   # one stage 1 for both
    stage1 = [(start, step) for out, start, step in spy.results if out == str(folder)]
    assert stage1 == [(0, 3), (3, 3)]              # trained once to its 3 steps; H found it finished
    assert r_ii.resolved_config["init"]["planning_pretrain"] == r_h.resolved_config["init"]["planning_pretrain"] \
        == str(folder.relative_to(root)) and r_ii.resolved_config["init"]["demos"] == "data/pretrain-44x1-32px.hdf5"
    saved = torch.load(folder / "checkpoint.pt", weights_only=False)
    trained = saved["ema"] if saved["ema"] is not None else saved["model"]
    trunk = [k for k in trained if not k.startswith("action_head.")]
    ii_start, h_start = spy.started[1], spy.started[3]     # stage 1, I-I; stage 1 (finished), H
    assert trunk and all(torch.equal(ii_start[k], trained[k]) for k in trunk)
    assert any(not torch.equal(ii_start[k], trained[k]) for k in trained if k.startswith("action_head."))  # fresh
    assert all(torch.equal(h_start[f"high.{k}"], trained[k]) for k in trunk)
    with pytest.raises(ConfigError,
                       match=r"extra\['planning_pretrain'\] sets stage 1.*spec.planning_pretrain is False"):
        tiny_spec("I-I", ("V",), extra=extra)
    with pytest.raises(ConfigError, match=r"PlanningPretrainSettings has no field\(s\) \['epochs'\]"):
        tiny_spec("I-I", ("V",), planning_pretrain=True, extra={"planning_pretrain": {"epochs": 1}})


def test_data_and_policy_extras_reach_the_dataset_and_the_evaluator(root):
    spec = tiny_spec(extra={"data": {"shift": 2, "action_key": "abs_actions"}, "policy": {"execute": 3}})
    (record,), _ = run_specs([spec], PROFILE, root=root, progress=False)
    assert record.resolved_config["data"]["shift"] == 2 \
        and record.resolved_config["data"]["action_key"] == "abs_actions"
    assert record.resolved_config["policy"] == {"execute": 3}
    with pytest.raises(ConfigError, match=r"extra\['data'\] has field\(s\) \['chunk'\] that are unknown or set by"):
        run_spec(tiny_spec(extra={"data": {"chunk": 3}}), PROFILE, root=root, progress=False)
    with pytest.raises(ConfigError, match=r"extra: PolicySettings has no field\(s\) \['horizon'\]; expected keys "
                                          r"among \['execute'\]"):
        tiny_spec(extra={"policy": {"horizon": 3}})


@pytest.fixture(scope="module")
def pretrained(root):
    """Two tiny caption-pretrained VLMs of size S (different step counts) and one of size B."""
    ids = {steps: experiment.prepare_pretrained_vlm("S", 32, {"demos_per_task": 1, "steps": steps}, root,
                                                    progress=False) for steps in (2, 3)}
    return ids


def test_the_pretrained_vlm_id_is_its_cache_file_and_enters_the_config_hash(root, pretrained, monkeypatch):
    two, three = pretrained[2], pretrained[3]
    assert two != three and two.startswith("S-") and (root / "cache" / "vlm" / f"{two}.pt").is_file()
    assert experiment.prepare_pretrained_vlm("S", 32, {"demos_per_task": 1, "steps": 2}, root, progress=False) == two
    base = tiny_spec()
    hashes = {base.config_hash(), tiny_spec(pretrained_vlm=two).config_hash(),
              tiny_spec(pretrained_vlm=three).config_hash()}
    assert len(hashes) == 3
    profile = dataclasses.replace(PROFILE, vlm_pretrain={"demos_per_task": 1, "steps": 2})
    filled = experiment.with_pretrained_vlm([base, tiny_spec("DP")], profile, root, progress=False)
    # the spec's VLM has the recipe's shape (its keypoint token): so has the VLM pretrained for it
    shaped = experiment.prepare_pretrained_vlm("S", 32, {"demos_per_task": 1, "steps": 2}, root, progress=False,
                                               vlm=base.extra.model["vlm"])
    assert shaped not in (two, three) and filled[0].pretrained_vlm == shaped
    assert filled[1].pretrained_vlm == ""   # DP has no VLM
    spy = StateSpy()
    monkeypatch.setattr(experiment, "train", spy)
    (record,), _ = run_specs([base], profile, root=root, progress=False)
    assert record.spec.pretrained_vlm == shaped and record.resolved_config["init"] == {"pretrained_vlm": shaped}
    saved = torch.load(root / "cache" / "vlm" / f"{shaped}.pt", weights_only=True)["state_dict"]
    started = spy.started[0]
    same = [k for k in saved if "embed" not in k and "lm_head" not in k]   # token rows are re-indexed
    assert same and all(torch.equal(started[f"vlm.{k}"], saved[k]) for k in same)


def test_a_pretrained_vlm_of_another_size_or_vocabulary_is_refused_by_name(root, pretrained, tmp_path):
    from vlaos_core.model.backbone import VLM, VLMConfig
    from vlaos_core.model.tokenizer import Tokenizer
    from vlaos_core.train.pretrain import init_from_file

    path = root / "cache" / "vlm" / f"{pretrained[2]}.pt"
    tokenizer = Tokenizer.fit(["pick up the cube"], loc_grid=2)
    other_size = VLM(VLMConfig.for_size("B", image_size=32, vocab_size=tokenizer.vocab_size))
    with pytest.raises(ValueError, match="is size S, this run's VLM is size B"):
        init_from_file(other_size, tokenizer, path)
    same_size = VLM(VLMConfig.for_size("S", image_size=32, vocab_size=tokenizer.vocab_size))
    with pytest.raises(ValueError, match="16x16 loc grid, this run's tokenizer a 2x2 one"):
        init_from_file(same_size, tokenizer, path)
    with pytest.raises(ConfigError, match="not a VLM of size B"):
        tiny_spec(size="B", pretrained_vlm=pretrained[2])
    with pytest.raises(ConfigError, match="not in"):
        run_spec(tiny_spec(pretrained_vlm="S-000000000000"), PROFILE, root=root, progress=False)


@pytest.mark.parametrize("kill_at", [4, 5], ids=["between tasks", "inside a task"])
def test_a_continual_run_learns_the_tasks_in_order_and_resumes_without_repeating_a_point(tmp_path, monkeypatch,
                                                                                         kill_at):
    spec = tiny_spec(protocol="continual", tasks_per_suite=2, train_steps=4, extra={"continual": {"points": 3}})
    calls = []
    real = experiment._evaluate

    def evaluate_then_die(run, spec, tasks, *args):   # evaluation 4: task 1's point 0, before it trains; 5: after
        calls.append([t.name for t in tasks])
        if len(calls) == kill_at:
            raise KeyboardInterrupt
        return real(run, spec, tasks, *args)

    monkeypatch.setattr(experiment, "_evaluate", evaluate_then_die)
    with pytest.raises(KeyboardInterrupt):
        run_spec(spec, PROFILE, root=tmp_path, progress=False)
    first, second = (t.name for t in get_suite("spatial")[:2])
    assert calls == ([[first]] * 3 + [[first, second]] * 2)[:kill_at]   # task 0's points 0-2, then task 1's
    evaluating = []

    def evaluate_again(run, spec, tasks, *args):
        calls.append("again")
        start = time.perf_counter()
        results = real(run, spec, tasks, *args)
        evaluating.append(time.perf_counter() - start)
        return results

    monkeypatch.setattr(experiment, "_evaluate", evaluate_again)
    record = run_spec(spec, PROFILE, root=tmp_path, progress=False)
    # the points not measured before the kill (6 in all), then the final evaluation: nothing repeated or skipped
    assert calls[kill_at:] == ["again"] * (6 - (kill_at - 1) + 1)
    # the evaluations along the sequence count as evaluation time, not training time
    assert record.phase_seconds["eval"] >= sum(evaluating) and record.phase_seconds["train"] > 0
    folder = tmp_path / "smoke" / "runs" / spec.config_hash()
    progress = json.loads((folder / "progress.json").read_text())
    assert progress["order"] == [first, second] and sorted(progress["points"]) == ["0/0", "0/1", "0/2",
                                                                                   "1/0", "1/1", "1/2"]
    matrix = record.resolved_config["continual"]["matrix"]
    assert matrix[0][1] == [None, None, None] and all(0 <= v <= 1 for v in matrix[1][0] + matrix[1][1])
    assert {"fwt", "nbt", "auc", "nbt_libero"} <= set(record.metrics) and record.steps_trained == 8
    assert [t.task for t in record.tasks] == [first, second]
    if kill_at == 5:
        return   # the bad-input checks below need to run once
    with pytest.raises(ConfigError, match=r"tasks_per_suite >= 2, got 1"):
        run_spec(tiny_spec(protocol="continual", tasks_per_suite=1), PROFILE, root=tmp_path)
    with pytest.raises(ConfigError, match=r"points'\]=3 \(the default when not set\): expected an integer in \[2, "
                                          r"train_steps \+ 1 = 2\]"):
        run_spec(tiny_spec(protocol="continual", tasks_per_suite=2, train_steps=1), PROFILE, root=tmp_path)
    with pytest.raises(ConfigError, match=r"points'\]=9: expected an integer in \[2, train_steps"):
        tiny_spec(protocol="continual", tasks_per_suite=2, extra={"continual": {"points": 9}})
    with pytest.raises(ConfigError, match=r"extra\['continual'\] sets .* expected protocol='continual'"):
        tiny_spec(extra={"continual": {"points": 2}})


def test_experience_replay_mixes_earlier_tasks_into_later_batches_and_continual_h_starts_from_scratch(tmp_path,
                                                                                                      monkeypatch):
    seen = []

    def spy(model, dataset, cfg):
        seen.append((type(dataset).__name__, len(dataset.get_batch([0, 1])["actions"])))
        return trainer.train(model, dataset, cfg)

    monkeypatch.setattr(experiment, "train", spy)
    replay = tiny_spec(protocol="continual", tasks_per_suite=2, extra={"continual": {"points": 2, "replay": 5}})
    run_spec(replay, PROFILE, root=tmp_path, progress=False)
    assert seen == [("TaskBatches", 2), ("TaskBatches", 4)]   # task 1's batches carry as many replayed samples
    seen.clear()
    h = tiny_spec("H", ("L",), protocol="continual", tasks_per_suite=2, extra={"continual": {"points": 2}})
    record = run_spec(h, PROFILE, root=tmp_path, progress=False)
    assert seen == [("TaskBatches", 2)] * 2 and record.resolved_config["init"] == "scratch"   # no I-I trained first
    for order, match in (([0, 0], r"order'\]=\[0, 0\]: repeated \[0\]; expected each of the 2 task indices"),
                         ([0, 5], r"unknown \[5\]; expected each of the 2 task indices 0..1 exactly once")):
        with pytest.raises(ConfigError, match=match):
            run_spec(tiny_spec(protocol="continual", tasks_per_suite=2, extra={"continual": {"order": order}}),
                     PROFILE, root=tmp_path)
    backwards = tiny_spec(protocol="continual", tasks_per_suite=2, extra={"continual": {"points": 2, "order": [1, 0]}})
    record = run_spec(backwards, PROFILE, root=tmp_path, progress=False)
    assert record.resolved_config["continual"]["order"] == [t.name for t in get_suite("spatial")[1::-1]]
    with pytest.raises(ConfigError, match=r"ContinualSettings.replay=-1: expected None or an integer >= 0"):
        tiny_spec(protocol="continual", tasks_per_suite=2, extra={"continual": {"replay": -1}})


def test_a_perturbed_spec_evaluates_its_unperturbed_twins_model_without_training_again(root, finished, monkeypatch):
    spec, (record,), _ = finished
    spy = TrainSpy()
    monkeypatch.setattr(experiment, "train", spy)
    perturbed = dataclasses.replace(spec, perturbations={"lighting": 1.0}, eval_perturbations="lighting")
    (again,), _ = run_specs([perturbed], PROFILE, root=root, progress=False)
    assert spy.results[0].start_step == spy.results[0].step == spec.train_steps   # resumed finished: no step
    assert again.steps_trained == record.steps_trained and again.config_hash != record.config_hash
    assert again.resolved_config["env"]["perturbations"] == {"lighting": 1.0}
    assert not (root / "smoke" / "runs" / perturbed.config_hash()).exists()

    with pytest.raises(ConfigError,
                       match=r"perturbations=\{'fog': 1.0\}: unknown perturbation\(s\) \['fog'\]; expected"):
        run_specs([dataclasses.replace(spec, perturbations={"fog": 1.0}, eval_perturbations="fog")], PROFILE, root=root)


def test_an_instruction_swap_evaluates_the_trained_model_told_the_next_tasks_instruction(tmp_path, monkeypatch):
    spec = tiny_spec(tasks_per_suite=2)
    (plain,), _ = run_specs([spec], PROFILE, root=tmp_path, progress=False)
    told = []
    real = experiment.evaluate
    monkeypatch.setattr(experiment, "evaluate", lambda *a, **k: told.append(k["instructions"]) or real(*a, **k))
    (swapped,), table = run_specs(PROFILE.instruction_swaps([spec]), PROFILE, root=tmp_path, progress=False)
    first, second = (result.task for result in plain.tasks)
    assert told[0] is not None and set(told[0]) == {first, second} and told[0][first] != told[0][second]
    assert swapped.spec.extra.swap_instructions and swapped.spec.training_spec() == spec
    assert swapped.config_hash != plain.config_hash and swapped.steps_trained == plain.steps_trained
    assert not (tmp_path / "smoke" / "runs" / swapped.config_hash).exists()   # no second training run
    assert table["extra.swap_instructions"].all()
    with pytest.raises(ConfigError, match=r"RunSettings.swap_instructions='yes': expected None or True"):
        tiny_spec(extra={"swap_instructions": "yes"})
    with pytest.raises(ConfigError, match=r"at least two tasks with different instructions.*tasks_per_suite >= 2"):
        run_spec(tiny_spec(extra={"swap_instructions": True}), PROFILE, root=tmp_path)


def test_a_perturbed_spec_alone_gets_its_twin_trained_and_recorded_first_and_continual_trains_its_own(tmp_path):
    twin = tiny_spec()
    perturbed = dataclasses.replace(twin, perturbations={"lighting": 1.0}, eval_perturbations="lighting")
    (record,), _ = run_specs([perturbed], PROFILE, root=tmp_path, progress=False)
    assert ResultStore(tmp_path / "smoke" / "results").has(twin) and record.steps_trained == twin.train_steps
    continual = tiny_spec(protocol="continual", tasks_per_suite=2, perturbations={"lighting": 1.0},
                          eval_perturbations="lighting")
    assert continual.training_spec() == continual   # its evaluations pick the checkpoint it carries forward


def test_a_redraw_names_every_missing_record_at_once_and_builds_nothing(tmp_path):
    plain, h = tiny_spec(), tiny_spec("H", ("L",))
    perturbed = dataclasses.replace(plain, perturbations={"lighting": 1.0}, eval_perturbations="lighting")
    store = ResultStore(tmp_path / "smoke" / "results")
    with pytest.raises(MissingRecordsError, match="3 of 3 spec") as error:
        run_specs([plain, h, perturbed], PROFILE, root=tmp_path, progress=False, use_cache="only")
    # the H and perturbed specs are named with the plain one: nothing ran, so no demo or run folder exists
    assert all(store.path_for(s).name in str(error.value) for s in (plain, h, perturbed))
    assert not (tmp_path / "data").exists() and not (tmp_path / "smoke" / "runs").exists()


def test_only_h_that_starts_from_an_integrated_model_waits_for_the_first_wave(tmp_path, monkeypatch):
    waves = []

    def record_waves(specs, run_fn, store, use_cache=True, **kwargs):
        if use_cache == "only":   # the final read: the waves are what this test is about
            raise StopIteration
        waves.append([s.label() for s in specs])

    monkeypatch.setattr(experiment, "run_experiment", record_waves)
    multitask_h, a = tiny_spec("H", ("L",)), tiny_spec()
    continual_h = tiny_spec("H", ("L",), protocol="continual", tasks_per_suite=2)
    with pytest.raises(StopIteration):
        run_specs([multitask_h, continual_h, a], PROFILE, root=tmp_path, progress=False)
    # continual H learns both levels from scratch, so it starts with A instead of after it; the multitask H's
    # declared source (I-I with its plans), absent from the list and untrained, runs between the two waves
    source = experiment.source_spec(multitask_h)
    assert source.paradigm == "I-I" and source.plans == ("L",)
    assert waves == [[continual_h.label(), a.label()], [source.label()], [multitask_h.label()], []]
