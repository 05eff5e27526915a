"""Sequential fine-tuning over a suite's tasks (`RunSpec.protocol="continual"`, the paper's Tables 5-6).

The tasks are the spec's (the suite's first `tasks_per_suite`), learned one after another in that order (or in
extra.continual.order, a permutation of their indices), as
LIBERO's Sequential baseline learns them: each task gets a fresh AdamW and cosine schedule for `train_steps`
steps, starting from the weights the previous task ended with. At `points` evaluation points along a task
(the first before any update, e = 0) the model is evaluated in closed loop on every task seen so far; the
best checkpoint on the current task (strict improvement) is kept and carried forward. The success matrix
c[i, j, e] gives FWT / NBT / AUC (evaluate/continual.py); the record carries them as run-level metrics, the
matrix in resolved_config["continual"], and per task the success after the last task.

Experience replay (extra.continual.replay = n > 0, LIBERO's ER): from the second task on, every batch
is joined by an equal-size batch from a buffer of the first n samples of each earlier task (data/replay.py;
a task's samples and the buffer are both drawn from the one dataset of the whole suite).
replay = 0 is the Sequential baseline.

Paradigm H learns both levels task by task from the start: the trained integrated model its high level
starts from in the multitask protocol (runner.integrated_source) has seen every task, which continual
learning forbids, so here the high level starts where I-I's model does.

One tokenizer and one set of norm stats, from the whole suite file, serve every task. Resume: each task
trains in its own folder (task_<i>/, the trainer resumes there) and every evaluation point is written to
progress.json as it is measured, so a run killed between tasks or inside one repeats and skips nothing.
"""
import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from vlaos_core.atomic import atomic_write, atomic_write_text
from vlaos_core.data.replay import TaskBatches, replay_buffer, task_samples
from vlaos_core.evaluate.continual import continual_metrics
from vlaos_core.spec import ConfigError, RunSpec
from vlaos_core.train.trainer import evaluated_state, load_checkpoint

CONTINUAL = {"points": 3,      # evaluation points per task (e = 0 included); the paper's LIBERO runs have 11
             "replay": 0,      # ER: samples per earlier task in the replay buffer (0: Sequential); LIBERO's ER
                               # keeps 1000
             "order": None}    # the learning order, a permutation of the task indices (None: as the suite lists them)
BEST = "best.pt"


def settings(spec: RunSpec) -> dict:
    """extra.continual's settings, CONTINUAL's where it sets none (the spec checked the values it sets; the
    default points are checked against the spec's steps here)."""
    out = {**CONTINUAL, **(spec.extra.continual.to_dict() if spec.extra.continual else {})}
    if out["points"] > spec.train_steps + 1:
        raise ConfigError(f"{spec.label()}: extra['continual']['points']={out['points']} (the default when not "
                          f"set): expected an integer in [2, train_steps + 1 = {spec.train_steps + 1}] (e = 0 and "
                          "at least the task's end)")
    return out


def ordered(spec: RunSpec, tasks: list) -> list:
    """The spec's tasks in the order they are learned: extra.continual.order (a permutation of their
    indices, like LIBERO's fixed task orders), or as listed."""
    order, n = settings(spec)["order"], len(tasks)
    if order is None:
        return list(tasks)
    repeated = sorted({i for i in order if order.count(i) > 1})
    unknown = [i for i in order if not 0 <= i < n]
    if repeated or unknown or len(order) != n:
        problems = [f"repeated {repeated}"] * bool(repeated) + [f"unknown {unknown}"] * bool(unknown)
        raise ConfigError(f"{spec.label()}: extra['continual']['order']={order}: "
                          f"{', '.join(problems) or f'{len(order)} indices'}; expected each of the {n} task indices "
                          f"0..{n - 1} exactly once ({[t.name for t in tasks]})")
    return [tasks[i] for i in order]


def run_sequence(spec: RunSpec, run, tasks: list, out_dir: Path, train_config, evaluate_on, train, progress) -> dict:
    """Learn `tasks` in order with `run` (build_run's model and dataset of the whole suite). `train_config(steps,
    stop_at, folder)` gives a task's TrainConfig, `evaluate_on(model, tasks)` the TaskResults on those tasks,
    `train` is the trainer. Leaves run.model with the weights kept after the last task. -> {"matrix": c as
    nested lists, "metrics": FWT / NBT / AUC, "order": task names, "eval_seconds": the time its evaluations took}."""
    points, replay = (settings(spec)[k] for k in ("points", "replay"))
    stops = np.linspace(0, spec.train_steps, points).round().astype(int).tolist()
    progress_path = out_dir / "progress.json"
    state = json.loads(progress_path.read_text()) if progress_path.exists() else {"order": [t.name for t in tasks],
                                                                                  "points": {}}
    if state["order"] != [t.name for t in tasks]:
        raise ConfigError(f"{progress_path}: a continual run over {state['order']}; this spec's order is "
                          f"{[t.name for t in tasks]}: expected the same tasks in the same order (or another folder)")
    model = run.model
    eval_seconds = 0.0   # the record's phase_seconds splits this run's time into training and evaluation
    for i, task in enumerate(tasks):
        folder = out_dir / f"task_{i}"
        if i:   # start from the best checkpoint of the task before
            model.load_state_dict(torch.load(out_dir / f"task_{i - 1}" / BEST, weights_only=False))
        # the task's samples (and the replay buffer) are views of the suite's dataset: no frame is loaded twice
        buffer = replay_buffer(run.dataset, [t.name for t in tasks[:i]], replay) if replay and i else None
        dataset = TaskBatches(run.dataset, task_samples(run.dataset, [task.name]),
                              replace(run.data_cfg, tasks=(task.name,)), buffer)
        start_weights = {k: v.clone() for k, v in model.state_dict().items()}
        for e, stop in enumerate(stops):
            key = f"{i}/{e}"
            if key in state["points"]:
                continue   # measured before a kill; its best checkpoint, if it was one, is on disk
            if stop:
                model.load_state_dict(start_weights)   # a fresh task starts here; a resumed one from its checkpoint
                result = train(model, dataset, train_config(spec.train_steps, stop, folder))
                model.load_state_dict(evaluated_state(load_checkpoint(result.checkpoint)[0]))
            start = time.perf_counter()
            rates = {r.task: r.successes / r.episodes for r in evaluate_on(model, tasks[:i + 1])}
            eval_seconds += time.perf_counter() - start
            earlier = [state["points"][f"{i}/{x}"][task.name] for x in range(e)]
            if not earlier or rates[task.name] > max(earlier):   # strict improvement: the first best is kept
                atomic_write(folder / BEST, lambda f: torch.save(model.state_dict(), f))
            state["points"][key] = rates    # after the best checkpoint: a kill in between redoes this point
            atomic_write_text(progress_path, json.dumps(state, indent=1))
            if progress:
                print(f"continual {spec.label()}: task {i} ({task.name}) point {e} (step {stop}): {rates}", flush=True)
    model.load_state_dict(torch.load(out_dir / f"task_{len(tasks) - 1}" / BEST, weights_only=False))
    names = [t.name for t in tasks]
    c = np.full((len(tasks), len(tasks), points), np.nan)
    for key, rates in state["points"].items():
        i, e = map(int, key.split("/"))
        for j, name in enumerate(names[:i + 1]):
            c[i, j, e] = rates[name]
    metrics = continual_metrics(c)
    return {"matrix": np.where(np.isnan(c), None, c).tolist(), "order": names, "stops": stops,
            "metrics": {**{k: metrics[k] for k in ("fwt", "nbt", "auc", "nbt_libero")}, "replay": float(replay)},
            "eval_seconds": eval_seconds}
