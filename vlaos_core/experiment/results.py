"""The results store: an experiment is data (RunSpecs), each finished run is one JSON record.

    spec = RunSpec(suite="long", paradigm="I-E", plans=("L", "V"), seed=1, train_steps=300)
    store = ResultStore("runs/quick")
    records = run_experiment(specs, run_fn, store)   # run_fn(spec) -> ResultRecord; cached specs are skipped
    table = store.table()                            # tidy: one row per run x task

Caching and resume. A record's file name ends in its spec's config hash (sha256 of the spec's canonical
JSON and the schema version, so dict order never matters). `run_experiment` runs only the specs without a
valid record and writes each record atomically the moment its run finishes, so an experiment killed at
any point resumes with every finished run kept and nothing half-written.

Trust. `load_all` reads every record and reports, by file name, those it will not use: invalid JSON, a
missing or malformed field, a schema_version other than this kit's (records are not migrated: rerun the
spec), a config hash that does not match the config in the file, or a second record of the same config.
Those files never reach `table()`.

Spec fields the findings read (see findings.py): `planning_pretrain` (the planning heads were pretrained
on the `pretrain` suite first, Table 3's last row), `eval_perturbations` ("none", or the label of the
perturbations applied at evaluation only, e.g. "all" for the generalization row), `protocol` ("multitask",
or "continual" for sequential fine-tuning, whose record carries run-level metrics fwt / nbt / auc). Per-task
metrics (e.g. the bottleneck study's dcs / ifs) go in `TaskResult.metrics`. Paradigm "DP" is the
from-scratch Diffusion-Policy-style baseline of Table 1.
"""
import dataclasses
import functools
import json
import math
import multiprocessing
import os
import platform
import re
import subprocess
import sys
import time
import warnings
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from datetime import datetime, timezone
from functools import lru_cache
from pathlib import Path

import pandas as pd
from tqdm import tqdm

from vlaos_core.atomic import atomic_write_text  # noqa: F401  (re-exported: the harness's writer)
from vlaos_core.evaluate.metrics import wilson_interval
from vlaos_core.experiment.launch import Launcher, SweepError, cluster_runs
from vlaos_core.spec import SCHEMA_VERSION, ConfigError, RunSpec, plans_label


class MissingRecordsError(ConfigError):
    """A redraw (use_cache="only") met specs that have no record; the message lists them."""


class RecordError(ValueError):
    """A result record (in memory or on disk) is malformed."""


@dataclass(frozen=True)
class TaskResult:
    """Closed-loop success on one task, plus optional per-task metrics (e.g. dcs, ifs)."""
    task: str
    episodes: int
    successes: int
    metrics: dict = field(default_factory=dict)

    def __post_init__(self):
        if not isinstance(self.task, str) or not self.task:
            raise RecordError(f"task must be a non-empty string, got {self.task!r}")
        for name in ("episodes", "successes"):
            if isinstance(getattr(self, name), bool) or not isinstance(getattr(self, name), int):
                raise RecordError(f"{self.task}: {name} must be an integer, got {getattr(self, name)!r}")
        if self.episodes < 1 or not 0 <= self.successes <= self.episodes:
            raise RecordError(f"{self.task}: need episodes >= 1 and 0 <= successes <= episodes, "
                              f"got {self.successes}/{self.episodes}")
        _check_numbers(f"{self.task}: metrics", self.metrics)

    @property
    def rate(self) -> float:
        return self.successes / self.episodes

    @property
    def interval(self) -> tuple[float, float]:
        """95% Wilson interval."""
        return wilson_interval(self.successes, self.episodes)

    def to_dict(self) -> dict:
        low, high = self.interval
        return {"task": self.task, "episodes": self.episodes, "successes": self.successes,
                "rate": self.rate, "ci_low": low, "ci_high": high, "metrics": dict(self.metrics)}

    @classmethod
    def from_dict(cls, data: dict) -> "TaskResult":
        return cls(data["task"], data["episodes"], data["successes"], data.get("metrics", {}))


@lru_cache(maxsize=1)
def git_commit() -> str:
    """HEAD of the repository this file lives in when this process imported it, or "unknown" outside git.
    Read once: a sweep's record made hours later names the commit of the code it ran, not one made since."""
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=Path(__file__).resolve().parent,
                             capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return out.stdout.strip() if out.returncode == 0 and out.stdout.strip() else "unknown"


git_commit()   # at import, when the code was read


def machine_info() -> dict:
    """Platform, CPU count, Python, and torch / CUDA when torch is importable (a fresh dict per call)."""
    return dict(_machine_info())


@lru_cache(maxsize=1)
def _machine_info() -> dict:  # cached, and torch imported here: it costs 1.5 s, which a records reader never needs
    info = {"platform": platform.platform(), "processor": platform.processor() or platform.machine(),
            "cpu_count": os.cpu_count(), "python": platform.python_version()}
    try:
        import torch
    except ImportError:
        return info
    info["torch"] = torch.__version__
    info["cuda"] = torch.cuda.get_device_name(0) if torch.cuda.is_available() else None
    return info


def _utc_now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


# Columns every table row has; metric names must not shadow them.
RUN_COLUMNS = ("config_hash", "profile", "commit", "created", "suite", "paradigm", "plans", "size",
               "action_loss", "data_fraction", "seed", "train_steps", "batch_size", "demos_per_task",
               "episodes_per_task", "planning_pretrain", "eval_perturbations", "protocol", "steps_trained",
               "seconds_per_step", "training_cost_s", "latency_ms", "planning_ms", "planning_share")
TASK_COLUMNS = ("task", "episodes", "successes", "rate", "ci_low", "ci_high")


@dataclass(frozen=True)
class ResultRecord:
    """Everything one finished run produced, with what is needed to trust and reproduce it."""
    spec: RunSpec
    tasks: tuple[TaskResult, ...]
    profile: str
    # Wall time per phase in the process that finished the run, e.g. {"train": 412.0, "eval": 95.3}: a run
    # resumed after a kill counts only what it trained since. steps_trained x seconds_per_step is its cost.
    phase_seconds: dict
    steps_trained: int
    seconds_per_step: float
    latency_ms: float | None = None  # inference per action chunk at batch 1 ...
    planning_ms: float | None = None  # ... and the part of it spent planning
    metrics: dict = field(default_factory=dict)          # run-level, e.g. {"fwt": .7, "nbt": .3, "auc": .25}
    resolved_config: dict = field(default_factory=dict)  # the full configs the run used (model, trainer, env)
    commit: str = field(default_factory=git_commit)
    machine: dict = field(default_factory=machine_info)
    created: str = field(default_factory=_utc_now)
    schema_version: int = SCHEMA_VERSION

    def __post_init__(self):
        if not isinstance(self.spec, RunSpec):
            raise RecordError(f"spec must be a RunSpec, got {type(self.spec).__name__}")
        tasks = tuple(self.tasks)
        object.__setattr__(self, "tasks", tasks)
        if not tasks or not all(isinstance(t, TaskResult) for t in tasks):
            raise RecordError(f"{self.spec.label()}: tasks must be a non-empty list of TaskResult")
        names = [t.task for t in tasks]
        if len(set(names)) != len(names):
            raise RecordError(f"{self.spec.label()}: a task appears twice in {names}")
        if not isinstance(self.profile, str) or not self.profile:
            raise RecordError(f"profile must be a non-empty string, got {self.profile!r}")
        _check_numbers("phase_seconds", self.phase_seconds, non_negative=True)
        _check_numbers("metrics", self.metrics)
        if isinstance(self.steps_trained, bool) or not isinstance(self.steps_trained, int) or self.steps_trained < 0:
            raise RecordError(f"steps_trained must be an integer >= 0, got {self.steps_trained!r}")
        _check_numbers("timings", {"seconds_per_step": self.seconds_per_step, "latency_ms": self.latency_ms,
                                   "planning_ms": self.planning_ms}, non_negative=True, optional=True)
        if self.planning_ms is not None and (self.latency_ms is None or self.planning_ms > self.latency_ms):
            raise RecordError(f"planning_ms ({self.planning_ms}) is part of latency_ms ({self.latency_ms}); "
                              "it must not exceed it")
        for name in ("resolved_config", "machine"):
            try:
                json.dumps(getattr(self, name), allow_nan=False)
            except (TypeError, ValueError) as error:
                raise RecordError(f"{name} must be JSON-serialisable: {error}") from None
        clashes = sorted((set(self.metrics) | {k for t in tasks for k in t.metrics})
                         & set(RUN_COLUMNS + TASK_COLUMNS))
        clashes += sorted(set(self.metrics) & {k for t in tasks for k in t.metrics})
        if clashes:
            raise RecordError(f"metric name(s) {clashes} clash with a table column or with each other")

    @property
    def config_hash(self) -> str:
        return self.spec.config_hash()

    @property
    def training_cost_s(self) -> float:
        """The paper's training cost: steps x time per step."""
        return self.steps_trained * self.seconds_per_step

    def to_dict(self) -> dict:
        return {"schema_version": self.schema_version, "config_hash": self.config_hash,
                "config": self.spec.to_dict(), "resolved_config": self.resolved_config,
                "seed": self.spec.seed, "profile": self.profile, "commit": self.commit,
                "machine": self.machine, "created": self.created,
                "phase_seconds": dict(self.phase_seconds),
                "training": {"steps": self.steps_trained, "seconds_per_step": self.seconds_per_step,
                             "cost_s": self.training_cost_s},
                "inference": {"latency_ms_per_chunk": self.latency_ms, "planning_ms_per_chunk": self.planning_ms},
                "metrics": dict(self.metrics), "tasks": [t.to_dict() for t in self.tasks]}

    @classmethod
    def from_dict(cls, data: dict) -> "ResultRecord":
        """Rebuild a record; raises RecordError naming the missing or bad field."""
        if not isinstance(data, dict):
            raise RecordError(f"a record must be a JSON object, got {type(data).__name__}")
        version = data.get("schema_version")
        if version != SCHEMA_VERSION:
            raise RecordError(f"written under schema_version {version!r}, this kit reads {SCHEMA_VERSION}; "
                              "rerun the spec to refresh it")
        try:
            record = cls(spec=RunSpec.from_dict(data["config"]),
                         tasks=tuple(TaskResult.from_dict(t) for t in data["tasks"]),
                         profile=data["profile"], phase_seconds=data["phase_seconds"],
                         steps_trained=data["training"]["steps"],
                         seconds_per_step=data["training"]["seconds_per_step"],
                         latency_ms=data["inference"]["latency_ms_per_chunk"],
                         planning_ms=data["inference"]["planning_ms_per_chunk"],
                         metrics=data["metrics"], resolved_config=data["resolved_config"],
                         commit=data["commit"], machine=data["machine"], created=data["created"])
        except KeyError as error:
            raise RecordError(f"missing field {error}") from None
        except ConfigError as error:
            raise RecordError(f"bad config: {error}") from None
        except (TypeError, AttributeError) as error:
            raise RecordError(f"malformed field: {error}") from None
        if data.get("config_hash") != record.config_hash:
            raise RecordError(f"config_hash {data.get('config_hash')!r} does not match its config "
                              f"(hash {record.config_hash}); the file was edited or written by other code")
        return record

    def rows(self) -> list[dict]:
        """One tidy row per task (the run's fields repeated on each)."""
        spec = self.spec
        run = {"config_hash": self.config_hash, "profile": self.profile, "commit": self.commit,
               "created": self.created, **{k: v for k, v in spec.to_dict().items() if k != "extra"},
               "plans": plans_label(spec.plans), "steps_trained": self.steps_trained,
               "seconds_per_step": self.seconds_per_step, "training_cost_s": self.training_cost_s,
               "latency_ms": self.latency_ms, "planning_ms": self.planning_ms,
               "planning_share": (self.planning_ms / self.latency_ms
                                  if self.planning_ms is not None and self.latency_ms else None)}
        run.update({f"extra.{k}": v for k, v in spec.extra.to_dict().items()})
        run.update({f"time_{k}_s": v for k, v in self.phase_seconds.items()})
        run.update(self.metrics)
        rows = []
        for task in self.tasks:
            low, high = task.interval
            rows.append({**run, "task": task.task, "episodes": task.episodes, "successes": task.successes,
                         "rate": task.rate, "ci_low": low, "ci_high": high, **task.metrics})
        return rows


def _check_numbers(what: str, values, non_negative: bool = False, optional: bool = False):
    if not isinstance(values, dict) or not all(isinstance(k, str) and k for k in values):
        raise RecordError(f"{what} must be a dict with non-empty string keys, got {values!r:.120}")
    for key, value in values.items():
        if value is None and optional:
            continue
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
                or (non_negative and value < 0):
            kind = "a finite number >= 0" if non_negative else "a finite number"
            raise RecordError(f"{what}[{key!r}] must be {kind}, got {value!r}")


def records_table(records) -> pd.DataFrame:
    """Tidy table of records: one row per run x task (the layout findings and notebooks read)."""
    rows = [row for record in records for row in record.rows()]
    return pd.DataFrame(rows, columns=None if rows else list(RUN_COLUMNS + TASK_COLUMNS))


class ResultsWarning(UserWarning):
    """Some record files were left out of a table (their names and reasons are in the message)."""


class ResultStore:
    """A folder of result records, one JSON file per run, named by the spec's label and config hash."""

    def __init__(self, root):
        self.root = Path(root)

    def path_for(self, spec: RunSpec) -> Path:
        slug = re.sub(r"[^A-Za-z0-9+.-]+", "_", f"{spec.suite}_{spec.paradigm}_{plans_label(spec.plans)}"
                                                f"_{spec.size}_seed{spec.seed}")
        return self.root / f"{slug}-{spec.config_hash()}.json"

    def write(self, record: ResultRecord) -> Path:
        if not isinstance(record, ResultRecord):
            raise RecordError(f"ResultStore.write expects a ResultRecord, got {type(record).__name__}")
        text = json.dumps(record.to_dict(), indent=1, allow_nan=False)
        return atomic_write_text(self.path_for(record.spec), text + "\n")

    def read(self, path) -> ResultRecord:
        """One record file; RecordError says what is wrong with it."""
        path = Path(path)
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError) as error:
            raise RecordError(f"unreadable: {error}") from None
        except json.JSONDecodeError as error:
            raise RecordError(f"invalid JSON ({error})") from None
        return ResultRecord.from_dict(data)

    def has(self, spec: RunSpec) -> bool:
        """True when a valid record of this exact config exists (a corrupt one does not count)."""
        path = self.path_for(spec)
        if not path.is_file():
            return False
        try:
            return self.read(path).config_hash == spec.config_hash()
        except RecordError:
            return False

    def load(self, spec: RunSpec) -> ResultRecord:
        return self.read(self.path_for(spec))

    def load_all(self) -> tuple[list[ResultRecord], list[str]]:
        """(valid records, problems): each problem is "file name: what is wrong"; those files are skipped."""
        records, problems, seen = [], [], {}
        for path in sorted(self.root.glob("*.json")) if self.root.is_dir() else []:
            try:
                record = self.read(path)
            except RecordError as error:
                problems.append(f"{path.name}: {error}")
                continue
            if record.config_hash in seen:
                problems.append(f"{path.name}: same config as {seen[record.config_hash]}; not counted twice")
                continue
            seen[record.config_hash] = path.name
            records.append(record)
        return records, problems

    def table(self) -> pd.DataFrame:
        """Tidy table of every valid record: one row per run x task. Skipped files are named in a
        ResultsWarning and listed in `table.attrs["problems"]`."""
        records, problems = self.load_all()
        if problems:
            warnings.warn(f"{len(problems)} record file(s) in {self.root} left out of the table:\n  "
                          + "\n  ".join(problems), ResultsWarning, stacklevel=2)
        table = records_table(records)
        table.attrs["problems"] = problems
        return table

    def export_csv(self, path) -> Path:
        """Write `table()` as CSV, atomically."""
        return atomic_write_text(path, self.table().to_csv(index=False))


def check_use_cache(use_cache) -> None:
    """True (reuse records), False (rerun and replace) or "only" (run nothing); 0 or "yes" is an error."""
    if not (isinstance(use_cache, bool) or use_cache == "only"):
        raise ConfigError(f"use_cache={use_cache!r}: expected True, False or 'only' (never train)")


def run_experiment(specs, run_fn, store: ResultStore, progress: bool = True,
                   use_cache: bool | str = True, jobs: int = 1, launcher: Launcher | None = None) -> list[ResultRecord]:
    """Run every spec that has no valid record yet; return the records of all specs, in order.

    `run_fn(spec) -> ResultRecord` trains and evaluates one spec. Each record is written atomically as soon
    as its run returns, so a killed experiment resumes where it stopped. Specs with the same config run
    once. A phase "total" (the run_fn's wall time) is added unless the run_fn reported one. A record file
    that exists but cannot be used is named in a ResultsWarning and rerun; use_cache=False reruns every
    spec and replaces its record; use_cache="only" runs nothing (a redraw from records) and raises a
    MissingRecordsError naming every spec without one.

    jobs > 1 runs the specs in that many worker processes (spawned: a forked torch can deadlock); `run_fn`
    must then be picklable (a module-level function or a functools.partial of one). Only this process
    writes records, so a worker that dies leaves none half-written; the specs whose runs failed are named
    in one SweepError once every other spec has finished. `launcher` (launch.Launcher) submits each spec as
    a cluster job instead, with the same guarantees.
    """
    specs = list(specs)
    bad = [s for s in specs if not isinstance(s, RunSpec)]
    if bad:
        raise ConfigError(f"run_experiment expects RunSpecs, got {type(bad[0]).__name__}: {bad[0]!r:.80}")
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise ConfigError(f"jobs={jobs!r}: expected a number of worker processes >= 1")
    check_use_cache(use_cache)
    unique = list({s.config_hash(): s for s in specs}.values())
    done = {}
    with tqdm(total=len(unique), desc="experiment", disable=not progress, file=sys.stderr) as bar:
        for spec in unique:
            record = _cached(store, spec, use_cache) if use_cache else None
            if record is not None:
                done[spec.config_hash()] = record
                bar.update(1)
        todo = [s for s in unique if s.config_hash() not in done]
        if todo and use_cache == "only":
            raise MissingRecordsError(f"{len(todo)} of {len(unique)} spec(s) have no usable record in {store.root}"
                                      " and use_cache='only' trains nothing; run them first (use_cache=True):\n  "
                                      + "\n  ".join(store.path_for(s).name for s in todo))
        for spec, record in _runs(todo, run_fn, jobs, bar, launcher):
            store.write(record)
            done[spec.config_hash()] = record
    if progress:
        print(f"experiment: {len(todo)} run(s), {len(unique) - len(todo)} from cache in {store.root}",
              file=sys.stderr)
    return [done[s.config_hash()] for s in specs]


def _runs(specs: list[RunSpec], run_fn, jobs: int, bar, launcher: Launcher | None):
    """(spec, record) of each spec as its run finishes: in this process, in `jobs` spawned workers, or as
    cluster jobs."""
    if launcher is not None:
        for spec, record in cluster_runs(specs, functools.partial(_run_one, run_fn=run_fn), launcher):
            bar.update(1)
            yield spec, record
        return
    if jobs == 1:
        for spec in specs:
            bar.set_postfix_str(spec.label())
            yield spec, _run_one(spec, run_fn)
            bar.update(1)
        return
    failed = []
    with ProcessPoolExecutor(jobs, mp_context=multiprocessing.get_context("spawn")) as pool:
        futures = {pool.submit(_run_one, spec, run_fn): spec for spec in specs}
        for future in as_completed(futures):
            spec = futures[future]
            try:
                record = future.result()
            except Exception as error:   # the run raised, or its worker died (BrokenProcessPool)
                failed.append(f"{spec.label()}: {type(error).__name__}: {(str(error).strip().splitlines() or [''])[0]}")
                continue
            bar.update(1)
            yield spec, record
    if failed:
        raise SweepError(f"{len(failed)} of {len(specs)} run(s) failed; rerun the same command to retry them:\n  "
                         + "\n  ".join(failed))


def _cached(store: ResultStore, spec: RunSpec, use_cache: bool | str = True) -> ResultRecord | None:
    path = store.path_for(spec)
    if not path.is_file():
        return None
    try:
        record = store.read(path)
    except RecordError as error:   # a redraw (use_cache "only") reruns nothing: the record is missing to it
        then = "counted as missing (a redraw trains nothing)" if use_cache == "only" else f"rerunning {spec.label()}"
        warnings.warn(f"{path.name}: {error}; {then}", ResultsWarning, stacklevel=3)
        return None
    return record if record.config_hash == spec.config_hash() else None


def _run_one(spec: RunSpec, run_fn) -> ResultRecord:
    start = time.perf_counter()
    record = run_fn(spec)
    if not isinstance(record, ResultRecord):
        raise RecordError(f"run_fn returned {type(record).__name__} for {spec.label()}; expected a ResultRecord")
    if record.config_hash != spec.config_hash():
        raise RecordError(f"run_fn returned a record of {record.spec.label()} for {spec.label()}")
    if "total" not in record.phase_seconds:
        record = dataclasses.replace(record, phase_seconds={**record.phase_seconds,
                                                            "total": time.perf_counter() - start})
    return record
