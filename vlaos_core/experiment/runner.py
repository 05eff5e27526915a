"""One RunSpec -> one ResultRecord: demos, model, training, closed-loop evaluation, inference latency.

    from vlaos_core.experiment.runner import run_specs
    records, table = run_specs(profile.representation_grid(), "quick", root="runs")

Layout under `root`:
    data/<suite>-<tasks>x<demos per task>-<px>px.hdf5     the demos, shared by every profile and spec
    data/image_tokenizers/<demos>-f<fraction>-seed<s>.pt  the frozen IF tokenizer, shared by a seed's variants
    <profile>/runs/<config hash>/                          the trainer's folder (checkpoint.pt, metrics.jsonl, ...);
                                                           a perturbed spec's is its unperturbed twin's
    <profile>/results/<label>-<config hash>.json           one record per finished spec (results.ResultStore)
A record names the files of its run (its trainer's folder, its demos) relative to `root`, so a copied or
committed runs folder names no machine's folders.

Resume. Demo collection resumes task by task (demos.collect), training from its last checkpoint
(train.train), and a spec with a record is not run again (results.run_experiment), so an experiment
killed at any point resumes where it stopped.

Seeds. Demo j of a task comes from episode seed DEMO_SEED + j (collect retries failures on the next
seeds, at most 2 x demos_per_task of them); evaluation episode i from EVAL_SEED + i. The two ranges never
meet, and every variant of an experiment meets the same evaluation episodes (paired comparisons). The
spec's seed drives weight init, data order and the data_fraction subset; the demos are the same for all.

Paradigm H. As in the paper's appendix C, H's high level starts from the trained integrated model with
the same plans, size, seed and budget: a dependency its registry entry declares (spec.PARADIGM_PARTS["H"]
.starts_from, I-I; source_spec), which run_specs trains first where no record and checkpoint of it exist, and
reuses where they do. The H run then fine-tunes the high level on its
planning losses and trains the low level on ground-truth plans, both in one run of `train_steps`: nothing
the low level reads carries a gradient back into the high level (vla.py detaches it). Under the continual
protocol H starts from scratch instead (that integrated model has seen every task; experiment/continual.py).

Pretrained VLM. `spec.pretrained_vlm` names a caption-pretrained VLM in `root/cache/vlm` (the paper's
LLaVA stage, train/pretrain.py); the run's VLM (H: the high level's, unless it comes from the integrated
model) starts from it. `prepare_pretrained_vlm` trains it once per size on the `pretrain` suite and returns
its id, the cache file's name, which carries the hash of its config, pretraining config and caption data:
so that hash is part of every dependent spec's config hash. `run_specs` fills it in for every spec with a VLM
when the profile sets `vlm_pretrain`.

The spec's fields say what every run reads; `spec.extra` (a spec.RunSettings: the IF tokenizer's steps,
DART demo noise, VLAConfig / TrainConfig / DatasetConfig overrides, Policy options, the bottleneck study's
seeds, swapped instructions, planning pretraining's and the continual protocol's settings) what some runs
read. Both are part of the config hash; the settings' own checks run when the spec is made, the checks that
need the suite or a config class here (_tasks, _overrides).

Planning pretraining (`spec.planning_pretrain`, Table 3's last row): `planning_stage` trains the VLM and the
planning heads alone on the `pretrain` suite first (cached, shared by the paradigms), then the spec's own
run fine-tunes from it; H fine-tunes it as its high level (instead of the trained I-I model) while its low
level trains, which is how the kit reads the paper's "fine-tune the pretrained VLM and planning heads
together with the action head".
"""
import dataclasses
import functools
import hashlib
import json
import os
import shutil
import statistics
import sys
import time
from dataclasses import fields
from pathlib import Path

import numpy as np
import torch

from vlaos_core.atomic import file_lock
from vlaos_core.data.collect import CollectionMismatch, collect
from vlaos_core.data.dataset import DatasetConfig, observation_batch, observation_keys, text_corpus
from vlaos_core.data.privileged import privileged_vector
from vlaos_core.evaluate.policy import Policy
from vlaos_core.evaluate.rollouts import episodes_frame, evaluate, swapped_instructions
from vlaos_core.experiment.bottleneck import with_bottleneck_scores
from vlaos_core.experiment.continual import ordered, run_sequence
from vlaos_core.experiment.launch import Launcher
from vlaos_core.experiment.profiles import Profile, get_profile
from vlaos_core.experiment.results import (
    ResultRecord,
    ResultStore,
    TaskResult,
    check_use_cache,
    records_table,
    run_experiment,
)
from vlaos_core.model.tokenizer import Tokenizer
from vlaos_core.model.vla import ACTION_PARTS, TIMED_CALLS, VLAConfig, time_chunk, trunk_state, vlm_config
from vlaos_core.paths import relative_to
from vlaos_core.sim import EnvConfig, get_suite, make_env
from vlaos_core.sim.perturb import validate as validate_perturbations
from vlaos_core.spec import PARADIGM_PARTS, REPRESENTATIONS, WITHOUT_VLM, ConfigError, PlanningPretrainSettings, RunSpec
from vlaos_core.train.build import IMAGE_TOKENIZER_STEPS, build_run
from vlaos_core.train.pretrain import PretrainConfig, cache_path, init_from_file, pretrained_vlm, scene_captions
from vlaos_core.train.trainer import TrainConfig, as_plain, evaluated_state, load_checkpoint, load_weights, train

DEMO_SEED = 0
EVAL_SEED = 10_000
# Fields extra.model / extra.train / extra.data may not set: the spec (or the data: views, loc grid) sets them.
SPEC_MODEL_FIELDS = ("paradigm", "plans", "size", "action_loss", "image_size", "n_views", "loc_grid")
SPEC_TRAIN_FIELDS = ("steps", "batch_size", "seed", "out_dir", "progress", "stop_at", "device")
SPEC_DATA_FIELDS = ("chunk", "n_hist", "image_size", "plans", "visual_plan_image", "tasks", "data_fraction", "seed",
                    "views", "point_cloud")
PLANNING_PRETRAIN = {"demos_per_task": 5, "steps": None}   # stage 1 of planning pretraining (None: train_steps)


def run_specs(specs, profile, root="runs", use_cache: bool | str = True, progress: bool = True, jobs: int = 1,
              device: str = "auto", launcher: Launcher | dict | None = None):
    """Run every spec without a record in `root/<profile>/results` (all of them with use_cache=False, which
    also retrains from scratch; none with use_cache="only", which raises on a missing record, though a profile
    with `vlm_pretrain` still prepares its pretrained VLM, whose id is part of every spec); return
    (records in spec order, their tidy table: one row per run x task).

    jobs > 1: that many worker processes, each with `profile.threads` torch threads or an equal share of the
    cores (two 2-thread processes on 2 cores run far slower than two 1-thread ones). H specs whose high level
    starts from an integrated run (starts_from_integrated) run after the others, so those runs are done first,
    and perturbed specs last, after the unperturbed twins whose trained models they evaluate (run as well, and
    recorded, when not listed); shared files (demos, image tokenizers, an H source outside the grid) are built
    once under a file lock. device "cuda" with several visible GPUs places the runs round-robin on them.
    `launcher` (launch.Launcher, or its fields as a dict) submits each spec as a cluster job instead of running it
    here."""
    profile = get_profile(profile) if isinstance(profile, str) else profile
    check_use_cache(use_cache)
    specs = with_pretrained_vlm(list(specs), profile, root, progress)
    store = ResultStore(Path(root) / profile.name / "results")
    launcher = Launcher.from_dict(launcher) if isinstance(launcher, dict) else launcher
    threads = profile.threads or (max(1, (os.cpu_count() or 1) // jobs) if jobs > 1 else torch.get_num_threads())
    # H after the integrated runs it starts from; a perturbed spec after the twin whose model it evaluates (run
    # too when the list lacks it: then no two perturbed workers train one folder at once)
    twins = [s.training_spec() for s in specs if s.training_spec() != s]
    trained = list(dict.fromkeys(s for s in specs + twins if s.training_spec() == s))
    after_source = [s for s in trained if starts_from_integrated(s)]
    sources = list(dict.fromkeys(source_spec(s) for s in after_source))   # their declared dependencies
    devices = _devices(device, specs + twins + sources)
    run_fn = functools.partial(_run_with_threads, threads=threads, devices=devices, profile=profile, root=root,
                               progress=progress and jobs == 1 and launcher is None, retrain=not use_cache)
    run_wave = functools.partial(run_experiment, run_fn=run_fn, store=store, progress=progress, jobs=jobs,
                                 launcher=launcher)
    if use_cache != "only":   # a redraw runs nothing: only the read below
        run_wave([s for s in trained if s not in after_source], use_cache=use_cache)
        # the H runs' sources that the first wave left without a record and checkpoint, trained before them
        run_wave([s for s in sources if not _trained(s, Path(root) / profile.name, store)], use_cache=False)
        run_wave(after_source, use_cache=use_cache)
        run_wave([s for s in specs if s.training_spec() != s], use_cache=use_cache)
    # all cached now, read in spec order; for a redraw, one check that names every missing record at once
    records = run_experiment(specs, run_fn, store, progress=False, use_cache="only")
    return records, records_table(records)


def starts_from_integrated(spec: RunSpec) -> bool:
    """Whether the run's high level starts from a trained integrated model (its paradigm's declared
    `starts_from`; integrated_source). Not under planning pretraining (stage 1 trains it) nor the continual
    protocol (both levels learn task by task, continual.py: an integrated model that saw every task is what
    continual learning forbids)."""
    return bool(PARADIGM_PARTS[spec.paradigm].starts_from) and spec.protocol != "continual" \
        and not spec.planning_pretrain


def source_spec(spec: RunSpec) -> RunSpec:
    """The run a starts_from_integrated spec starts from: its paradigm's `starts_from` with the same plans, size,
    seed and budget (a perturbed or bottleneck-study H's is its plain twin's)."""
    return dataclasses.replace(spec.training_spec(), paradigm=PARADIGM_PARTS[spec.paradigm].starts_from)


def _run_with_threads(spec: RunSpec, threads: int, devices: dict, **kwargs) -> ResultRecord:
    """run_spec with `threads` torch threads (restored after) on its device: what one worker of run_specs runs."""
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        return run_spec(spec, device=devices[spec.config_hash()], **kwargs)
    finally:
        torch.set_num_threads(before)


def check_device(device: str) -> None:
    """A device the runs can use: auto, cpu, or cuda / cuda:N on a machine with CUDA."""
    if device not in ("auto", "cpu") and not device.startswith("cuda"):
        raise ConfigError(f"device={device!r}: expected 'auto', 'cpu', 'cuda' or 'cuda:N'")
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise ConfigError(f"device={device!r}: CUDA is not available on this machine; expected 'auto' or 'cpu'")


def _devices(device: str, specs: list[RunSpec]) -> dict[str, str]:
    """Each spec's device: `device` itself, or with "cuda" and several visible GPUs, cuda:0, cuda:1, ... in turn."""
    check_device(device)
    unique = list(dict.fromkeys(s.config_hash() for s in specs))
    if device == "cuda" and torch.cuda.device_count() > 1:
        return {h: f"cuda:{i % torch.cuda.device_count()}" for i, h in enumerate(unique)}
    return {h: device for h in unique}


def with_pretrained_vlm(specs: list[RunSpec], profile: Profile, root, progress: bool = True) -> list[RunSpec]:
    """The specs, each with a VLM (every paradigm but DP and the references) set to start from the profile's pretrained
    VLM of
    its size (prepared once per size) when the profile has `vlm_pretrain` and the spec names none."""
    if not profile.vlm_pretrain:
        return specs
    ids = {}
    out = []
    for spec in specs:
        if spec.paradigm not in WITHOUT_VLM and not spec.pretrained_vlm:
            vlm = (spec.extra.model or {}).get("vlm", {})   # the VLM's shape overrides (the recipe's keypoints)
            key = (spec.size, spec.image_size, json.dumps(vlm, sort_keys=True))
            if key not in ids:
                ids[key] = prepare_pretrained_vlm(spec.size, spec.image_size, profile.vlm_pretrain, root, progress,
                                                  vlm=vlm)
            spec = dataclasses.replace(spec, pretrained_vlm=ids[key])
        out.append(spec)
    return out


def prepare_pretrained_vlm(size: str, image_size: int, settings: dict, root="runs", progress: bool = True,
                           vlm: dict | None = None) -> str:
    """Caption-pretrain the VLM of `size` (with `vlm`'s VLMConfig overrides, e.g. the recipe's keypoint token)
    on the pretrain suite (settings: demos_per_task, steps), once: the result is cached in root/cache/vlm.
    Returns its id (the cache file's stem, "<size>-<hash>")."""

    unknown = sorted(set(settings) - {"demos_per_task", "steps"})
    if unknown:
        raise ConfigError(f"vlm_pretrain has unknown key(s) {unknown}; expected demos_per_task, steps")
    root = Path(root)
    source = demo_file("pretrain", get_suite("pretrain"), settings.get("demos_per_task", 5), image_size,
                       root / "data", progress)
    cfg = vlm_config(VLAConfig(size=size, image_size=image_size, vlm=dict(vlm or {})),
                     vocab_size=5)   # (vocabulary: not in the hash)
    pcfg = dataclasses.replace(PretrainConfig(), **({"steps": settings["steps"]} if "steps" in settings else {}))
    captions = scene_captions(source, pcfg.frame_stride, pcfg.seed)
    pretrained_vlm(cfg, captions, pcfg=pcfg, cache_dir=root / "cache" / "vlm", progress=progress)
    return cache_path(cfg, captions, pcfg, root / "cache" / "vlm").stem


def run_spec(spec: RunSpec, profile, root="runs", progress: bool = True, retrain: bool = False,
             device: str = "auto") -> ResultRecord:
    """Collect (or reuse) the demos, train (resuming a checkpoint unless `retrain`), evaluate, time inference.
    `device` ("auto", "cpu", "cuda", "cuda:1") is where it trains and evaluates; on CUDA training runs under
    bf16 autocast unless the spec's extra.train says otherwise. The record notes the device."""

    profile = get_profile(profile) if isinstance(profile, str) else profile
    if not isinstance(profile, Profile):
        raise TypeError(f"profile must be a Profile or a profile name, got {type(profile).__name__}")
    root = Path(root)
    tasks = _tasks(spec)   # before anything is written: an unknown suite fails here
    extra = spec.extra
    image_size = spec.image_size
    model_cfg = _model_config(spec)
    eval_env = EnvConfig(image_size=image_size, perturbations=spec.perturbations, point_cloud=model_cfg.point_cloud)
    policy_options = spec.extra.policy.to_dict() if spec.extra.policy else {}
    out_dir = root / profile.name / "runs" / spec.training_spec().config_hash()   # a perturbed spec: its twin's
    train_cfg = _train_config(spec, spec.train_steps, out_dir, progress, device)
    phases = {}

    start = time.perf_counter()
    data_path = spec_demo_file(spec, root, progress)
    phases["data"] = time.perf_counter() - start

    start = time.perf_counter()
    if retrain and out_dir.exists() and spec.training_spec() == spec:   # a perturbed spec evaluates its twin's model
        shutil.rmtree(out_dir)
    data_cfg = DatasetConfig(data_fraction=spec.data_fraction, seed=spec.seed,
                             **_overrides(extra, "data", DatasetConfig, SPEC_DATA_FIELDS))
    # The frozen IF tokenizer depends only on the training frames and seed: one per seed serves every variant.
    tokenizer_path = root / "data" / "image_tokenizers" / f"{data_path.stem}-f{spec.data_fraction}-seed{spec.seed}.pt"
    source = _source(spec, profile, root, data_path, data_cfg, progress, device)
    run = build_run(str(data_path), model_cfg, data_cfg, out_dir, seed=spec.seed, image_tokenizer_path=tokenizer_path,
                    image_tokenizer_steps=extra.image_tokenizer_steps or IMAGE_TOKENIZER_STEPS,
                    tokenizer=source["tokenizer"] if source else None, **(source or {}).get("budgets", {}))
    if source:
        load_trunk(run.model, source["state"])
    elif spec.pretrained_vlm:
        init_pretrained_vlm(run, spec.pretrained_vlm, root, spec.label())
    sequence = None
    if spec.protocol == "continual":   # the tasks one after another, evaluated along the way (continual.py)
        tasks = ordered(spec, tasks)
        sequence = run_sequence(
            spec, run, tasks, out_dir,
            lambda steps, stop, folder: dataclasses.replace(_train_config(spec, steps, folder, progress, device),
                                                            stop_at=stop),
            lambda model, subset: _evaluate(run, spec, subset, eval_env, profile.n_envs, policy_options, False),
            train, progress)
        log_dir, steps_trained = out_dir / f"task_{len(tasks) - 1}", len(tasks) * spec.train_steps
    else:
        result = train(run.model, run.dataset, train_cfg)
        load_weights(run.model, result.checkpoint)   # the EMA weights when the run keeps an EMA
        log_dir, steps_trained = out_dir, result.step
    sequence_eval = sequence["eval_seconds"] if sequence else 0.0   # a continual run evaluates as it trains
    phases["train"] = time.perf_counter() - start - sequence_eval
    _log(progress, f"{spec.label()}: trained {steps_trained} steps in {out_dir}")

    start = time.perf_counter()
    task_results = _evaluate(run, spec, tasks, eval_env, profile.n_envs, policy_options, progress)
    task_results = with_bottleneck_scores(task_results, _policy(run, policy_options), spec, tasks, eval_env,
                                          EVAL_SEED, profile.n_envs)
    latency_ms, planning_ms = chunk_latency(run, tasks[0], eval_env)
    phases["eval"] = time.perf_counter() - start + sequence_eval

    log = [json.loads(line) for line in (log_dir / "metrics.jsonl").read_text().splitlines() if line]
    # Median log window: robust to the first window's warm-up and to a window cut by a resume.
    seconds_per_step = statistics.median(train_cfg.batch_size / line["samples_per_s"] for line in log)
    losses = {f"train_{k}": v for k, v in log[-1].items() if k not in ("step", "epoch", "lr", "samples_per_s")}
    resolved = _resolved_config(spec, profile, root, run, train_cfg, eval_env, data_path, tasks, policy_options,
                                source)
    if sequence:
        resolved["continual"] = {k: sequence[k] for k in ("order", "stops", "matrix")}
        losses |= sequence["metrics"]
    return ResultRecord(spec=spec, tasks=task_results, profile=profile.name, phase_seconds=phases,
                        steps_trained=steps_trained, seconds_per_step=seconds_per_step, latency_ms=latency_ms,
                        planning_ms=planning_ms, metrics=losses, resolved_config=resolved)


def _source(spec: RunSpec, profile: Profile, root: Path, data_path, data_cfg, progress, device) -> dict | None:
    """What a run starts from besides its own initialisation: the planning-pretrained stage, or the integrated
    model an H run takes its high level from; None for a run from scratch (or from a pretrained VLM)."""
    if spec.planning_pretrain:
        return planning_stage(spec, profile, root, data_path, data_cfg, progress, device)
    if starts_from_integrated(spec):
        return integrated_source(spec, profile, root)
    return None


def _resolved_config(spec: RunSpec, profile: Profile, root: Path, run, train_cfg, eval_env, data_path, tasks,
                     policy_options, source) -> dict:
    """Everything a record says about how its run was made: the resolved configs, demos, device, start."""
    eval_cfg = {"seed": EVAL_SEED, "episodes_per_task": spec.episodes_per_task, "n_envs": profile.n_envs,
                "max_steps": spec.eval_max_steps, "history": run.model_cfg.n_hist}
    return {"model": as_plain(run.model.cfg),
            "train": {**as_plain(train_cfg), "out_dir": relative_to(root, train_cfg.out_dir)},
            "data": as_plain(run.data_cfg), "env": eval_env.to_dict(), "eval": eval_cfg,
            "demos": {"file": relative_to(root, data_path), "seed": DEMO_SEED, "tasks": [t.name for t in tasks],
                      "demos_per_task": spec.demos_per_task, "demos_used": run.dataset.num_demos,
                      "samples": len(run.dataset)},
            "parameters": sum(p.numel() for p in run.model.parameters() if p.requires_grad),
            "latency": {"calls": TIMED_CALLS, "batch": 1, "device": str(next(run.model.parameters()).device)},
            "threads": torch.get_num_threads(),
            "device": str(next(run.model.parameters()).device),
            "policy": policy_options,
            "init": (source["init"] if source
                     else {"pretrained_vlm": spec.pretrained_vlm} if spec.pretrained_vlm else "scratch"),
            "profile": profile.to_dict()}


def spec_demo_file(spec: RunSpec, root="runs", progress: bool = True) -> Path:
    """The demo file the spec trains on, in root/data: collected when missing, so a notebook redrawn from
    committed records can still look inside its data."""
    return demo_file(spec.suite, _tasks(spec), spec.demos_per_task, spec.image_size, Path(root) / "data", progress,
                     noise=spec.extra.demo_noise or 0.0, point_cloud=_model_config(spec).point_cloud)


def demo_file(suite: str, tasks, demos_per_task: int, image_size: int, data_dir, progress: bool = True,
              noise: float = 0.0, point_cloud: int = 0) -> Path:
    """The annotated demo file of these tasks (`noise`: DART noise, demos.record_demo; `point_cloud`: points
    recorded per step for a 3D model): reused when it was collected with these settings (demos.collect
    decides), collected again otherwise."""

    suffix = (f"-noise{noise:g}" if noise else "") + (f"-pc{point_cloud}" if point_cloud else "")
    path = Path(data_dir) / f"{suite}-{len(tasks)}x{demos_per_task}-{image_size}px{suffix}.hdf5"
    settings = dict(seed=DEMO_SEED, config=EnvConfig(image_size=image_size, point_cloud=point_cloud), tasks=tasks,
                    progress=progress, noise=noise)
    with file_lock(path):   # parallel workers (run_specs' jobs) collect a shared file once
        try:
            summary = collect(suite, demos_per_task, path, overwrite=False, **settings)
        except CollectionMismatch as error:
            _log(progress, f"{path}: {error.reason}; collecting it again")
            summary = collect(suite, demos_per_task, path, overwrite=True, **settings)
    _log(progress, f"demos: {'reusing' if summary['reused'] else 'collected'} {path}")
    return path


@torch.no_grad()
def chunk_latency(run, task, config) -> tuple[float, float]:
    """(ms per action chunk, ms of it spent planning) at batch 1 on one real observation of `task`: the
    median of TIMED_CALLS predict_chunk calls after a warm-up (vla.time_chunk). Planning time is the model's own timing
    breakdown (vla.py's last_timing); a model that reports none (DP) does not plan."""

    env = make_env(task, config)
    try:
        obs = env.reset(seed=EVAL_SEED).observation
        privileged = env.privileged()
    finally:
        env.close()
    model, n_hist = run.model.eval(), run.model_cfg.n_hist
    keys = observation_keys(run.data_cfg.views, getattr(run.model_cfg, "point_cloud", 0))
    batch = observation_batch({k: np.stack([obs[k]] * n_hist)[None] for k in keys}, [task.instruction],
                              run.tokenizer, run.dataset.stats, run.data_cfg.views)
    names = getattr(run.model.cfg, "state_names", ())   # the oracle's input (its ReferenceConfig's)
    if names:
        batch["privileged"] = torch.from_numpy(privileged_vector(privileged, names))[None, None]
    device = next(model.parameters()).device
    timing = time_chunk(model, {k: v.to(device) for k, v in batch.items()})
    return timing["total_ms"], timing.get("planning_ms", 0.0)


def _trained(spec: RunSpec, profile_root: Path, store: ResultStore | None = None) -> bool:
    """A record and the checkpoint beside it: a run another one can start from."""
    store = store or ResultStore(profile_root / "results")
    return store.has(spec) and (profile_root / "runs" / spec.config_hash() / "checkpoint.pt").is_file()


def integrated_source(spec: RunSpec, profile: Profile, root) -> dict:
    """The trained integrated model H's high level starts from (source_spec, which run_specs runs first):
    -> {init, tokenizer, state}. Refused, naming it, when it has not been trained here."""
    source, profile_root = source_spec(spec), Path(root) / profile.name
    folder = profile_root / "runs" / source.config_hash()
    if not _trained(source, profile_root):
        raise ConfigError(f"{spec.label()} starts its high level from {source.label()}, which has no record and "
                          f"checkpoint under {profile_root}: run both through run_specs, which trains it first")
    checkpoint = folder / "checkpoint.pt"
    ckpt, _ = load_checkpoint(checkpoint)
    return {"init": {"from_integrated": source.label(), "checkpoint": relative_to(root, checkpoint)},
            "tokenizer": Tokenizer.load(folder / "tokenizer.json"), "state": evaluated_state(ckpt)}


def planning_stage(spec: RunSpec, profile: Profile, root, data_path: Path, data_cfg: DatasetConfig, progress: bool,
                   device: str = "auto") -> dict:
    """Stage 1 of planning pretraining (the paper's Table 3, last row): the planning parts alone, the VLM and
    the spec's planning heads, trained with the planning losses only (an I-I model with action_weight 0) on
    the `pretrain` suite, LIBERO-90's role. Cached in root/<profile>/planning/<hash>/ and shared by every
    paradigm with the same plans, size, seed and budget: I-I and I-E fine-tune it whole with a fresh action
    head, H fine-tunes it as its high level while its low level trains (stage 2 is the spec's own run, on
    its own suite). One tokenizer, fitted on both suites' texts, serves both stages; the IF head keeps stage
    1's frozen image tokenizer, so its bit labels mean the same in both. extra.planning_pretrain:
    {"demos_per_task": 5, "steps": the spec's train_steps}. -> {init, tokenizer, state}."""
    settings = {**PLANNING_PRETRAIN, **(spec.extra.planning_pretrain or PlanningPretrainSettings()).to_dict()}
    steps = settings["steps"] or spec.train_steps
    pretrain_path = demo_file("pretrain", get_suite("pretrain"), settings["demos_per_task"], spec.image_size,
                              Path(root) / "data", progress)
    text_cfg = dataclasses.replace(data_cfg, plans=spec.plans).validate()
    texts, loc_grid = text_corpus(str(pretrain_path), text_cfg)
    texts += text_corpus(str(data_path), text_cfg)[0]
    tokenizer = Tokenizer.fit(texts, loc_grid=loc_grid or 16)
    # The plan heads' position tables must fit both suites' labels: the longest text of either bounds them.
    longest = max(len(tokenizer.encode(text)) for text in texts)
    budgets = {REPRESENTATIONS[plan].max_len: longest for plan in spec.plans if not REPRESENTATIONS[plan].image}
    # Stage 1 trains no action side, so what only the action head reads stays out of it: a 3D model's point
    # cloud (the pretrain suite's demos have none) and the keypoints handed to the action head (trunk_state
    # drops both parts anyway), with the head's direct read of them.
    action_side = ("point_cloud", "action_keypoints", "direct_inputs")
    model = spec.extra.model and {k: v for k, v in spec.extra.model.items() if k not in action_side}
    extra = dataclasses.replace(spec.extra, planning_pretrain=None, model=model)
    stage = dataclasses.replace(spec.training_spec(), suite="pretrain", paradigm="I-I", planning_pretrain=False,
                                train_steps=steps, demos_per_task=settings["demos_per_task"], tasks_per_suite=None,
                                extra=extra)
    identity = json.dumps({"stage": stage.to_dict(), "vocabulary": tokenizer.to_dict()}, sort_keys=True)
    folder = Path(root) / profile.name / "planning" / hashlib.sha256(identity.encode()).hexdigest()[:16]
    with file_lock(folder):   # the paradigms sharing it may run in parallel workers
        model_cfg = dataclasses.replace(_model_config(stage), action_weight=0.0)
        run = build_run(str(pretrain_path), model_cfg, data_cfg, folder, seed=spec.seed, tokenizer=tokenizer,
                        image_tokenizer_steps=spec.extra.image_tokenizer_steps or IMAGE_TOKENIZER_STEPS,
                        **budgets)
        _log(progress, f"{spec.label()}: planning pretraining on the pretrain suite ({steps} steps) in {folder}")
        result = train(run.model, run.dataset, _train_config(stage, steps, folder, progress, device))
    ckpt, _ = load_checkpoint(result.checkpoint)
    return {"init": {"planning_pretrain": relative_to(root, folder), "steps": steps,
                     "demos": relative_to(root, pretrain_path)},
            "tokenizer": tokenizer, "state": evaluated_state(ckpt), "budgets": budgets}


def load_trunk(model, state: dict) -> None:
    """Start `model` from a trained integrated model's state without its action head: H's high level
    (from_integrated), or an I-I / I-E model's VLM and planning heads (its own action head stays fresh)."""
    if PARADIGM_PARTS[model.cfg.paradigm].hierarchical:
        model.from_integrated(state)
        return
    missing, unexpected = model.load_state_dict(trunk_state(state), strict=False)
    wrong = [k for k in missing if not k.startswith(ACTION_PARTS)] + list(unexpected)
    if wrong:
        raise ConfigError(f"the pretrained planning parts do not match {model.cfg.paradigm} with plans "
                          f"{model.cfg.plans}: {wrong[:5]}")


def _model_config(spec: RunSpec) -> VLAConfig:
    return VLAConfig(paradigm=spec.paradigm, plans=spec.plans, size=spec.size, action_loss=spec.action_loss,
                     image_size=spec.image_size, **_overrides(spec.extra, "model", VLAConfig, SPEC_MODEL_FIELDS))


def _train_config(spec: RunSpec, steps: int, out_dir: Path, progress: bool, device: str) -> TrainConfig:
    return TrainConfig(**{"warmup_steps": round(0.05 * steps),
                          "ckpt_every": max(1, min(steps // 10, 500)),   # a kill loses <= 10%
                          "bf16": device.startswith("cuda"),
                          **_overrides(spec.extra, "train", TrainConfig, SPEC_TRAIN_FIELDS)},
                       steps=steps, batch_size=spec.batch_size, seed=spec.seed, out_dir=str(out_dir),
                       progress=progress, device=device).validate()


def init_pretrained_vlm(run, vlm_id: str, root, who: str) -> Path:
    """Start the run's VLM (H: the high level's) from the cached pretrained VLM `vlm_id`; returns its file."""

    path = Path(root) / "cache" / "vlm" / f"{vlm_id}.pt"
    if not path.is_file():
        raise ConfigError(f"{who}: pretrained VLM {vlm_id!r} is not in {path.parent}; make it "
                        "with experiment.prepare_pretrained_vlm (run_specs does when the profile sets vlm_pretrain)")
    init_from_file(getattr(run.model, "high", run.model).vlm, run.tokenizer, path)
    return path


def _policy(run, policy_options: dict) -> Policy:
    """The trained model in memory (its evaluated weights loaded) as the evaluator's policy."""
    return Policy(run.model, run.tokenizer, run.dataset.stats, views=run.data_cfg.views,
                  action_key=run.data_cfg.action_key, **policy_options)


def _evaluate(run, spec: RunSpec, tasks, config, n_envs: int, policy_options: dict,
              progress: bool) -> list[TaskResult]:
    policy = _policy(run, policy_options)
    told = swapped_instructions(tasks) if spec.extra.swap_instructions else None
    episodes = evaluate(policy, tasks, spec.episodes_per_task, n_envs=n_envs, seed=EVAL_SEED, config=config,
                        max_steps=spec.eval_max_steps, history=run.model_cfg.n_hist,
                        progress=progress, instructions=told)
    frame = episodes_frame(episodes)
    frame["subtask_rate"] = frame["subtasks_completed"] / frame["n_subtasks"]
    return [TaskResult(task.name, int(len(rows)), int(rows["success"].sum()),
                       {"subtask_rate": float(rows["subtask_rate"].mean()), **_cut_short(rows)})
            for task in tasks for rows in [frame[frame["task"] == task.name]]]


def _cut_short(rows) -> dict:
    """{"cut_short": n} for a task whose episodes the simulator ended early (an unstable simulation:
    EpisodeResult's failure), so the record shows them; {} otherwise, as every record with none."""
    n = int((rows["failure"] != "").sum())
    return {"cut_short": n} if n else {}


def _tasks(spec: RunSpec) -> list:
    """The spec's tasks; every spec setting that needs the suite or a config class to check (the spec checked
    the rest when it was made) is checked here, before any work."""
    for key, config_class, reserved in (("model", VLAConfig, SPEC_MODEL_FIELDS), ("train", TrainConfig,
                                        SPEC_TRAIN_FIELDS), ("data", DatasetConfig, SPEC_DATA_FIELDS)):
        _overrides(spec.extra, key, config_class, reserved)
    if (spec.eval_perturbations == "none") != (not spec.perturbations):
        raise ConfigError(f"{spec.label()}: eval_perturbations={spec.eval_perturbations!r} with perturbations="
                          f"{spec.perturbations!r}: expected a non-empty {{factor: strength in [0, 1]}} (factors: "
                          "sim.PERTURBATIONS) together with the set's label (e.g. 'all'), or neither")
    try:
        validate_perturbations(spec.perturbations)
    except ValueError as error:
        raise ConfigError(f"{spec.label()}: perturbations={spec.perturbations!r}: {error}") from None
    if 2 * spec.demos_per_task > EVAL_SEED - DEMO_SEED:
        raise ConfigError(f"{spec.label()}: demos_per_task={spec.demos_per_task} would reach the evaluation seeds "
                        f"(from {EVAL_SEED}); expected at most {(EVAL_SEED - DEMO_SEED) // 2}")
    tasks = get_suite(spec.suite)   # UnknownTaskError (a ValueError) lists the valid suites
    n = spec.tasks_per_suite
    if n is not None and n > len(tasks):
        raise ConfigError(f"{spec.label()}: tasks_per_suite={n}: expected None or an integer in [1, {len(tasks)}] "
                          f"(suite {spec.suite!r} has {len(tasks)} tasks)")
    if spec.protocol == "continual":
        if len(tasks[:n]) < 2:
            raise ConfigError(f"{spec.label()}: the continual protocol learns tasks one after another; expected "
                              f"tasks_per_suite >= 2, got {n}")
        ordered(spec, tasks[:n])   # checks extra.continual's learning order here, before any work
    if spec.extra.swap_instructions:
        try:
            swapped_instructions(tasks[:n])
        except ValueError as error:
            raise ConfigError(f"{spec.label()}: extra['swap_instructions']: {error}; expected tasks_per_suite >= 2") \
                from None
    return tasks[:n]


def _overrides(extra, key: str, config_class, reserved) -> dict:
    """extra.<key> as keyword arguments of config_class, refusing unknown fields and those the spec sets."""
    given = getattr(extra, key) or {}
    known = {f.name for f in fields(config_class)} - set(reserved)
    bad = sorted(set(given) - known)
    if bad:
        raise ConfigError(f"extra[{key!r}] has field(s) {bad} that are unknown or set by the spec itself; "
                        f"expected {config_class.__name__} fields among {sorted(known)}")
    return given


def _log(progress: bool, message: str) -> None:
    if progress:
        print(message, file=sys.stderr)
