"""Collection: the scripted experts run into demo files (`python -m vlaos_core collect`).

Collection: demo j of a task tries episode seeds seed, seed+1, ... until demos_per_task successes (at most
2 * demos_per_task tries); failed episodes are dropped and counted. No-op steps (delta norm below noop_tol with
the gripper command unchanged, as OpenVLA cleaned LIBERO) are removed. Each finished task is written atomically
to `.<out>.parts/<task index>.hdf5`; a killed collection run again with the same arguments reuses those parts
and only collects the missing tasks. The final file is assembled in a temp file and os.replace'd, so `out`
is either absent, the previous version, or complete. The command never replaces a file silently: an existing
`--out` collected with the same settings is reused, one with other settings is refused (naming them) unless
`--overwrite`.
"""
import argparse
import hashlib
import json
import os
import shutil
import sys
import time
from pathlib import Path

import h5py
import numpy as np
from tqdm import tqdm

from vlaos_core import paths
from vlaos_core.data import annotate
from vlaos_core.data.annotate import AnnotationConfig
from vlaos_core.data.demos import ACTION_RANGE, EXTRA_OBS_KEYS, FORMAT, OBS_KEYS, STEP_KEYS, demo_number, write_demo
from vlaos_core.diff import settings_diff
from vlaos_core.sim import EnvConfig, get_suite, get_task, make_env, make_expert


def noop_mask(actions: np.ndarray, tol: float = 1e-4) -> np.ndarray:
    """True for no-op steps: delta (dx..dyaw) norm below tol and the gripper command unchanged from the previous
    step (OpenVLA's LIBERO cleaning). The first and last steps are always kept (the last carries the success)."""
    per_arm = actions.reshape(len(actions), -1, 5)   # [T, arms, 5]
    still = np.linalg.norm(per_arm[..., :4], axis=(1, 2)) < tol
    same_grip = np.r_[False, np.all(per_arm[1:, :, 4] == per_arm[:-1, :, 4], axis=1)]
    noop = still & same_grip
    noop[-1] = False
    return noop


NOISE_PROBABILITY = 0.2   # DART noise hits this share of steps: the expert must settle between hits to finish


def record_demo(env, expert, seed: int, noop_tol: float = 1e-4, noise: float = 0.0) -> dict | None:
    """Run the expert for one episode; the demo dict (no-ops removed), or None if the task was not solved.

    noise > 0 (DART): on a share NOISE_PROBABILITY of the steps the executed motion is the expert's plus
    Gaussian noise of that standard deviation (in action units, dx, dy, dz only, clipped to [-1, 1]; noise
    on the yaw made the expert flip between its two equivalent grasp yaws), while the recorded labels stay
    the expert's own action and target. The expert re-reads the state every step, so the demos show states a
    little off its path,
    labelled with the action that steers back: what a cloned policy meets once its own errors compound."""
    ts = env.reset(seed=seed)
    expert.reset()
    rng = np.random.default_rng([seed, 1])
    steps = {key: [] for key in STEP_KEYS}
    obs = {key: [] for key in OBS_KEYS + tuple(k for k in EXTRA_OBS_KEYS if k in ts.observation)}
    while not ts.last():
        observation = ts.observation
        steps["states"].append(env.get_state())
        steps["subtask_index"].append(env.subtask_index())
        action = expert.act(ts)
        steps["actions"].append(action)
        steps["abs_actions"].append(np.array(expert.abs_target, dtype=np.float32))
        for key in obs:
            source = "ee_yaw" if key == "ee_ori" else key
            obs[key].append(observation[source])
        if noise and rng.random() < NOISE_PROBABILITY:
            action = action.copy()
            action[:3] = np.clip(action[:3] + rng.normal(0.0, noise, 3), -1.0, 1.0)
        ts = env.step(action)
        steps["rewards"].append(ts.reward)
        steps["dones"].append(ts.last())
    if not env.success():
        return None
    demo = {"actions": np.asarray(steps["actions"], np.float32),
            "abs_actions": np.asarray(steps["abs_actions"], np.float32),
            "states": np.asarray(steps["states"], np.float64),
            "dones": np.asarray(steps["dones"], np.uint8),
            "rewards": np.asarray(steps["rewards"], np.float32),
            "subtask_index": np.asarray(steps["subtask_index"], np.int32),
            "obs": {key: np.asarray(values) for key, values in obs.items()}}
    keep = ~noop_mask(demo["actions"], noop_tol)
    demo = {key: (value[keep] if key != "obs" else {k: v[keep] for k, v in value.items()})
            for key, value in demo.items()}
    demo["noops_removed"] = int((~keep).sum())
    return demo


def _atomic_h5(path: Path):
    """A temp file beside `path` for the caller to write and os.replace into place. Its name is fixed, so the
    leftover of a killed run is simply overwritten by the next one."""
    tmp = path.with_name(f".{path.name}.tmp")
    return tmp, h5py.File(tmp, "w")


def _collect_task(task, index: int, config, demos_per_task: int, seed: int, annotation_cfg, noop_tol: float,
                  noise: float, part: Path, run_key: str, bar) -> dict:
    """Collect one task into its part file (atomic), or reuse the part a previous run left."""

    if part.exists():
        with h5py.File(part, "r") as f:
            if f.attrs.get("run_key") == run_key:
                bar.update(demos_per_task)
                return json.loads(f.attrs["summary"])
    env = make_env(task, config)
    expert = make_expert(env)
    tmp, f = _atomic_h5(part)
    kept = failed = noops = steps = 0
    try:
        with f:
            data = f.create_group("data")
            for attempt in range(2 * demos_per_task):
                if kept == demos_per_task:
                    break
                demo = record_demo(env, expert, seed + attempt, noop_tol, noise)
                if demo is None:
                    failed += 1
                    continue
                group = write_demo(data, f"demo_{kept}", demo, task, seed + attempt)
                if annotation_cfg is not None:
                    annotate.write_annotations(group, annotate.annotate_demo(env, demo, seed + attempt,
                                                                             annotation_cfg))
                kept, noops, steps = kept + 1, noops + demo["noops_removed"], steps + len(demo["actions"])
                bar.update(1)
            summary = {"task": task.name, "index": index, "demos": kept, "failed": failed,
                       "noops_removed": noops, "steps": steps}
            f.attrs.update({"run_key": run_key, "summary": json.dumps(summary)})
        os.replace(tmp, part)
    finally:
        tmp.unlink(missing_ok=True)
        env.close()  # frees its renderer's GL context before the next task makes one
    return summary


def collect_settings(suite: str, tasks, config, seed: int, demos_per_task: int, noop_tol: float, noise: float,
                     annotation_cfg) -> dict:
    """Everything that decides a collected file's content; stored in it (data.attrs['collect']) so that a
    later collect into the same path can tell a reuse from an overwrite."""
    specs = json.dumps([t.to_dict() for t in tasks], sort_keys=True).encode()
    return {"suite": suite, "tasks": [t.name for t in tasks], "task_specs": hashlib.sha256(specs).hexdigest()[:12],
            "env": config.to_dict(), "seed": seed, "demos_per_task": demos_per_task, "noop_tol": noop_tol,
            "noise": noise, "annotation": annotation_cfg and annotation_cfg.to_dict()}


class CollectionMismatch(ValueError):
    """An existing output file that was not collected with the requested settings (`reason` says how)."""

    def __init__(self, out: Path, reason: str):
        super().__init__(f"--out {out} exists and {reason}; use another --out, or --overwrite to replace it")
        self.reason = reason


def _existing_collection(out: Path, settings: dict) -> list[dict] | None:
    """The per-task summaries of `out` when it exists and was collected with exactly `settings`, None when it
    does not exist; any other existing file is refused (CollectionMismatch, naming what differs)."""
    if not out.exists():
        return None
    try:
        with h5py.File(out, "r") as f:
            stored = f["data"].attrs.get("collect") if isinstance(f.get("data"), h5py.Group) else None
    except OSError:
        raise CollectionMismatch(out, "is not a readable HDF5 file") from None
    if stored is None:
        raise CollectionMismatch(out, "has no collect settings (data.attrs['collect'])")
    stored = json.loads(stored)
    diff = settings_diff(stored["settings"], settings)
    if diff:
        raise CollectionMismatch(out, f"was collected with other settings ({'; '.join(diff)})")
    return stored["per_task"]


def collect(suite: str, demos_per_task: int, out: str | os.PathLike, seed: int = 0, config=None,
            annotate: bool = True, progress: bool = True, tasks=None, annotation_config=None,
            noop_tol: float = 1e-4, noise: float = 0.0, overwrite: bool = True) -> dict:
    """Collect scripted demos for every task of `suite` (or the given `tasks`: names or Task objects of it)
    into one HDF5 file; `noise` injects DART noise into the executed actions (record_demo). Returns a
    summary dict (counts, dropped failures, removed no-ops, speed, size; reused: True when nothing was
    collected). overwrite=False (the command's default): an existing `out` collected with the same settings
    is reused as it is, any other existing file is refused (CollectionMismatch naming what differs)."""

    if demos_per_task < 1:
        raise ValueError(f"demos_per_task must be >= 1, got {demos_per_task}")
    if not 0.0 <= noise <= 1.0:
        raise ValueError(f"noise={noise}: expected a standard deviation in [0, 1] action units")
    config = config or EnvConfig()
    missing = [c for c in ("agentview", "eye_in_hand") if c not in config.cameras]
    if missing:
        raise ValueError(f"demos record both cameras; EnvConfig.cameras={config.cameras} lacks {missing}")
    # a task by its full name '<suite>/<name>' or, within `suite`, by its name alone
    tasks = get_suite(suite) if tasks is None else [
        get_task(t if "/" in t else f"{suite}/{t}") if isinstance(t, str) else t for t in tasks]
    foreign = [t.name for t in tasks if t.suite != suite]
    if foreign:
        raise ValueError(f"tasks {foreign} are not in suite {suite!r}; a file holds one suite")
    annotation_cfg = (annotation_config or AnnotationConfig()) if annotate else None
    if annotation_cfg is not None:
        annotation_cfg.check(config.image_size)

    out = paths.output_file("--out", out)
    settings = collect_settings(suite, tasks, config, seed, demos_per_task, noop_tol, noise, annotation_cfg)
    reused = None if overwrite else _existing_collection(out, settings)
    if reused is not None:
        return _summary(out, suite, len(tasks), reused, seconds=0.0, reused=True)
    out.parent.mkdir(parents=True, exist_ok=True)
    parts = out.with_name(f".{out.name}.parts")
    parts.mkdir(exist_ok=True)
    start = time.perf_counter()
    summaries = []
    with tqdm(total=demos_per_task * len(tasks), desc=f"collect {suite}", unit="demo", disable=not progress) as bar:
        for index, task in enumerate(tasks):
            run_key = json.dumps({"task": task.to_dict(), "config": config.to_dict(), "seed": seed,
                                  "demos_per_task": demos_per_task, "noop_tol": noop_tol, "noise": noise,
                                  "annotation": annotation_cfg and annotation_cfg.to_dict()}, sort_keys=True)
            summaries.append(_collect_task(task, index, config, demos_per_task, seed, annotation_cfg, noop_tol,
                                           noise, parts / f"{index:03d}.hdf5", run_key, bar))
    num_demos = sum(s["demos"] for s in summaries)
    if num_demos == 0:
        raise RuntimeError(f"the expert solved none of the {sum(s['failed'] for s in summaries)} episodes; "
                           f"no file written")

    tmp, f = _atomic_h5(out)
    try:
        with f:
            data = f.create_group("data")
            next_demo = 0
            for index in range(len(tasks)):
                with h5py.File(parts / f"{index:03d}.hdf5", "r") as part:
                    for name in sorted(part["data"], key=demo_number):
                        part.copy(part["data"][name], data, name=f"demo_{next_demo}")
                        next_demo += 1
            data.attrs.update({
                "format": FORMAT, "env_args": json.dumps(config.to_dict()), "suite": suite,
                "tasks": json.dumps([t.name for t in tasks]), "num_demos": num_demos,
                "total": sum(s["steps"] for s in summaries), "seed": seed,
                "problem_info": json.dumps({"language_instruction": tasks[0].instruction}),
                "action_range": ACTION_RANGE,
                "collect": json.dumps({"settings": settings, "per_task": summaries})})
        os.replace(tmp, out)
    finally:
        tmp.unlink(missing_ok=True)
    shutil.rmtree(parts)
    return _summary(out, suite, len(tasks), summaries, time.perf_counter() - start, reused=False)


def _summary(out: Path, suite: str, n_tasks: int, summaries: list[dict], seconds: float, reused: bool) -> dict:
    num_demos, size = sum(s["demos"] for s in summaries), out.stat().st_size
    return {"out": str(out), "suite": suite, "tasks": n_tasks, "num_demos": num_demos,
            "failed_dropped": sum(s["failed"] for s in summaries),
            "noops_removed": sum(s["noops_removed"] for s in summaries),
            "total_steps": sum(s["steps"] for s in summaries), "seconds": round(seconds, 2),
            "demos_per_s": round(num_demos / seconds, 3) if seconds else None, "bytes": size,
            "bytes_per_demo": size // num_demos, "reused": reused, "per_task": summaries}


def main_collect(argv: list[str]) -> int:

    parser = argparse.ArgumentParser(prog="python -m vlaos_core collect",
                                     description="collect scripted demonstrations of a suite into one HDF5 file")
    parser.add_argument("--suite", required=True, help="spatial, object, goal, long or pretrain")
    parser.add_argument("--demos-per-task", type=int, required=True)
    parser.add_argument("--out", required=True, help="output .hdf5 path")
    parser.add_argument("--seed", type=int, default=0, help="first episode seed (demo j tries seed + j, ...)")
    parser.add_argument("--image-size", type=int, default=EnvConfig().image_size)
    parser.add_argument("--tasks", default=None, help="comma-separated task names, e.g. put_red_cube_in_bowl or "
                        "goal/put_red_cube_in_bowl "
                        "(default: the whole suite)")
    parser.add_argument("--noise", type=float, default=0.0,
                        help="DART noise: std of the noise added to the executed actions (labels stay clean)")
    parser.add_argument("--point-cloud", type=int, default=0, metavar="N",
                        help="also record a point cloud of N points per step (obs/point_cloud [T, N, 6]; 0: none)")
    parser.add_argument("--no-annotate", action="store_true", help="skip the planning annotations")
    parser.add_argument("--P", type=int, default=None, help="loc grid of the annotations (default 16)")
    parser.add_argument("--K", type=int, default=None, help="foresight horizon of the annotations (default 8)")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace an existing --out collected with other settings (default: refuse; the "
                             "same settings reuse it)")
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    overrides = {k: v for k, v in (("P", args.P), ("K", args.K)) if v is not None}
    try:
        summary = collect(args.suite, args.demos_per_task, args.out, seed=args.seed,
                          config=EnvConfig(image_size=args.image_size, point_cloud=args.point_cloud),
                          annotate=not args.no_annotate, progress=not args.no_progress,
                          tasks=args.tasks.split(",") if args.tasks else None,
                          annotation_config=AnnotationConfig(**overrides), noise=args.noise,
                          overwrite=args.overwrite)
    except ValueError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    per_task = summary.pop("per_task")
    if summary["reused"]:
        print(f"{args.out} was collected with these settings already; reusing it", file=sys.stderr)
    print(f"kept {summary['num_demos']} demos of {summary['tasks']} tasks; dropped {summary['failed_dropped']} "
          f"failed; removed {summary['noops_removed']} no-op steps", file=sys.stderr)
    for s in per_task:
        if s["demos"] < args.demos_per_task:
            print(f"warning: {s['task']}: only {s['demos']} of {args.demos_per_task} demos succeeded",
                  file=sys.stderr)
    print(json.dumps(summary))
    return 0
