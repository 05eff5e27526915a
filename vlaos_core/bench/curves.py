"""What `bench learn` runs (bench/learn.py is its command line): each configuration trained for its CPU budget
with closed-loop evaluations along the way, resumable, and the report of the curves (learning.csv,
ablation.csv, learning_curves.png, configs.json). The module docstring of bench/learn.py says what each
column and file means.
"""
import copy
import csv
import hashlib
import io
import json
import sys
import textwrap
import time
from dataclasses import asdict, replace
from pathlib import Path

import torch

from vlaos_core.atomic import atomic_write_text
from vlaos_core.bench.learn_config import FLAT_REFERENCES, BenchSettings, LearnConfig
from vlaos_core.bench.measure import count_flops, peak_matmul_gflops
from vlaos_core.data.dataset import DatasetConfig
from vlaos_core.evaluate.metrics import wilson_interval
from vlaos_core.evaluate.policy import Policy
from vlaos_core.evaluate.rollouts import evaluate
from vlaos_core.experiment.runner import EVAL_SEED, demo_file, init_pretrained_vlm, prepare_pretrained_vlm
from vlaos_core.model.vla import VLAConfig
from vlaos_core.report.viz import save_figure
from vlaos_core.sim import EnvConfig, get_suite
from vlaos_core.spec import REFERENCES
from vlaos_core.train.build import build_run
from vlaos_core.train.trainer import EMA, TrainConfig, load_weights, make_optimizer, train, train_step


def resolved_configs(cfg: LearnConfig, bench: BenchSettings):
    """(VLAConfig, DatasetConfig, TrainConfig without its step count) of a configuration, validated: a field
    that does not fit is named before any demo is collected."""

    model_cfg = VLAConfig.from_dict({"paradigm": cfg.paradigm, "plans": cfg.plans, "size": cfg.size,
                                     "action_loss": cfg.action_loss, "image_size": bench.image_size, **cfg.model})
    data_cfg = DatasetConfig.from_dict({"seed": bench.seed, "image_size": bench.image_size, **cfg.data})
    train_cfg = TrainConfig(**{"seed": bench.seed, "warmup_steps": 0, **cfg.train, "batch_size": cfg.batch_size,
                               "progress": False})   # warmup 0 until the step count is known (run_config)
    return model_cfg.validate(), data_cfg.validate(), train_cfg.validate()


def build(cfg: LearnConfig, bench: BenchSettings, root: Path, out_dir: Path):
    """(built run, train config without its step count, evaluation tasks, CPU seconds of its pretrained VLM's
    pretraining: 0 when it starts from scratch)."""

    model_cfg, data_cfg, train_cfg = resolved_configs(cfg, bench)
    tasks = get_suite(bench.suite)[:bench.tasks]
    data_path = demo_file(bench.suite, tasks, bench.demos_per_task, bench.image_size, root / "data", progress=True,
                          noise=cfg.demo_noise)
    run = build_run(str(data_path), model_cfg, data_cfg, out_dir, seed=bench.seed,
                    image_tokenizer_path=root / "data" / "image_tokenizers" / f"{data_path.stem}-learn.pt")
    pretrain_cpu = 0.0
    if cfg.vlm_pretrain is not None:   # the same cached VLM experiment.run_spec starts from (Profile.vlm_pretrain)
        vlm_id = prepare_pretrained_vlm(cfg.size, bench.image_size, cfg.vlm_pretrain, root, vlm=cfg.model.get("vlm"))
        path = init_pretrained_vlm(run, vlm_id, root, f"bench learn configuration {cfg.name!r}")
        saved = torch.load(path, map_location="cpu", weights_only=True)
        pretrain_cpu = float(saved.get("cpu_seconds", saved["seconds"]))   # older caches recorded wall time only
    return run, replace(train_cfg, out_dir=str(out_dir)), tasks, pretrain_cpu


def measure_step_cpu(run, train_cfg, steps: int) -> float:
    """CPU seconds per training step of this configuration: `steps` timed steps (after one warm-up) of the
    trainer's own step (train.train_step) on a copy of the model, with batches of random samples."""

    probe = copy.deepcopy(run.model).train()
    optimizer = make_optimizer(probe, train_cfg)
    ema = EMA(probe, train_cfg.ema) if train_cfg.ema else None
    generator = torch.Generator().manual_seed(0)
    for step in range(steps + 1):
        if step == 1:
            start = time.process_time()
        indices = torch.randint(len(run.dataset), (train_cfg.batch_size,), generator=generator).tolist()
        train_step(probe, probe, run.dataset.get_batch(indices), optimizer, ema, train_cfg, step)
    return (time.process_time() - start) / steps


def train_flops_per_step(run, batch_size: int) -> int:

    probe = copy.deepcopy(run.model).train()
    batch = run.dataset.get_batch(list(range(batch_size)))
    return count_flops(lambda: probe(batch)["loss"].backward())


def evaluate_point(run, cfg: LearnConfig, tasks, bench: BenchSettings, checkpoint: str) -> dict:
    """Closed-loop successes of the checkpoint's weights (its EMA when it has one) on the fixed seeds."""

    model = copy.deepcopy(run.model)
    load_weights(model, checkpoint)
    policy = Policy(model, run.tokenizer, run.dataset.stats, views=run.data_cfg.views,
                    action_key=run.data_cfg.action_key, **cfg.policy)
    start, cpu_start = time.perf_counter(), time.process_time()
    episodes = evaluate(policy, tasks, bench.episodes, n_envs=bench.n_envs, seed=EVAL_SEED,
                        config=EnvConfig(image_size=bench.image_size), max_steps=bench.eval_max_steps,
                        history=run.model_cfg.n_hist, progress=False)
    successes = sum(e.success for e in episodes)
    low, high = wilson_interval(successes, len(episodes))
    per_task = {t.name: sum(e.success for e in episodes if e.task == t.name) for t in tasks}
    return {"successes": successes, "episodes": len(episodes), "rate": successes / len(episodes), "low": low,
            "high": high, "per_task": per_task, "eval_wall_s": time.perf_counter() - start,
            "eval_cpu_s": time.process_time() - cpu_start}


def run_config(cfg: LearnConfig, bench: BenchSettings, root: Path, peak_gflops) -> dict:
    """Train one configuration for the budget with evaluations along the way; resumes a killed bench."""

    # What the points depend on (the name and note do not change them): its folder's name.
    # (steps only when set: configurations from before the field keep their folders)
    identity = {"config": {k: v for k, v in asdict(cfg).items()
                           if k not in ("name", "note") and not (k == "steps" and v is None)},
                "bench": asdict(bench)}
    key = hashlib.sha256(json.dumps(identity, sort_keys=True).encode()).hexdigest()[:12]
    out_dir = root / "learn" / key
    state_path = out_dir / "progress.json"
    state = json.loads(state_path.read_text()) if state_path.exists() else {"identity": identity, "points": []}
    threads_before = torch.get_num_threads()
    torch.set_num_threads(cfg.threads)
    try:
        run, train_cfg, tasks, pretrain_cpu = build(cfg, bench, root, out_dir)
        if "steps" not in state:
            seconds = measure_step_cpu(run, train_cfg, bench.probe_steps)
            steps = cfg.steps or int(60 * bench.budget_min / seconds)
            if steps < bench.evals:
                raise ValueError(f"bench learn configuration {cfg.name!r}: {steps} steps (a budget of "
                                 f"{bench.budget_min} CPU-minutes at the measured {seconds:.2f} CPU-s per step, or its "
                                 f"own 'steps'), fewer than one per evaluation point (--evals {bench.evals}); raise "
                                 "--budget-min or lower --evals")
            state.update(steps=steps, cpu_s_per_step=seconds, flops_per_step=train_flops_per_step(run, cfg.batch_size))
            # kept before training starts: a bench killed before its first point resumes the same schedule
            atomic_write_text(state_path, json.dumps(state, indent=2) + "\n")
        steps = state["steps"]
        train_cfg = replace(train_cfg, steps=steps, ckpt_every=max(1, steps // bench.evals),
                            log_every=max(1, min(50, steps // bench.evals)),
                            warmup_steps=cfg.train.get("warmup_steps", min(50, steps // 10)))
        for point in range(len(state["points"]) + 1, bench.evals + 1):
            stop = steps if point == bench.evals else round(steps * point / bench.evals)
            result = train(run.model, run.dataset, replace(train_cfg, stop_at=stop))
            done = state["points"][-1] if state["points"] else {"train_cpu_s": 0.0, "train_wall_s": 0.0}
            row = {"point": point, "step": result.step, "samples": result.step * cfg.batch_size,
                   "train_cpu_s": done["train_cpu_s"] + result.cpu_time_s,
                   "train_wall_s": done["train_wall_s"] + result.wall_time_s,
                   "pretrain_cpu_s_amortised": pretrain_cpu / bench.amortise_over,
                   "loss": result.final_loss, "samples_per_s": result.samples_per_s}
            row["cpu_min"] = (row["train_cpu_s"] + row["pretrain_cpu_s_amortised"]) / 60
            row.update(evaluate_point(run, cfg, tasks, bench, result.checkpoint))
            state["points"].append(row)
            atomic_write_text(state_path, json.dumps(state, indent=2) + "\n")
            print(f"{cfg.name}: step {row['step']}/{steps}, {row['cpu_min']:.1f} CPU-min, success "
                  f"{row['successes']}/{row['episodes']} [{row['low']:.2f}, {row['high']:.2f}], loss {row['loss']:.4f}",
                  file=sys.stderr, flush=True)
        points = [{"config": cfg.name, "seed": bench.seed, **p} for p in state["points"]]
        train_cpu, train_wall = points[-1]["train_cpu_s"], points[-1]["train_wall_s"]
        samples = points[-1]["samples"]
        peak = peak_gflops(cfg.threads)
        return {"name": cfg.name, "seed": bench.seed, "config": asdict(cfg), "steps": steps, "samples": samples,
                "samples_per_s": samples / train_wall, "samples_per_cpu_s": samples / train_cpu,
                "gflop_per_step": state["flops_per_step"] / 1e9, "peak_gflops_fp32": peak,
                "fraction_of_peak": state["flops_per_step"] * steps / train_wall / 1e9 / peak,
                "train_cpu_s": train_cpu, "pretrain_cpu_s": pretrain_cpu,
                "eval_s_per_episode": sum(p["eval_wall_s"] for p in points) / sum(p["episodes"] for p in points),
                "checkpoints": [{k: p[k] for k in ("step", "cpu_min", "successes", "episodes", "rate", "low", "high")}
                                for p in points],
                "rows": points}
    finally:
        torch.set_num_threads(threads_before)


CSV_COLUMNS = ("config", "seed", "point", "step", "samples", "train_cpu_s", "pretrain_cpu_s_amortised", "cpu_min",
               "train_wall_s", "samples_per_s", "loss", "successes", "episodes", "rate", "low", "high",
               "eval_wall_s", "eval_cpu_s")


def by_config(results: list[dict]) -> dict[str, list[dict]]:
    """Each configuration's results, one per training seed, in invocation order."""
    grouped: dict[str, list[dict]] = {}
    for r in results:
        grouped.setdefault(r["name"], []).append(r)
    return grouped


def pooled_points(runs: list[dict]) -> list[dict]:
    """A configuration's points pooled over its seeds: successes and episodes summed (Wilson interval of the
    pool), step and CPU-minutes averaged. One seed: its own points."""
    pooled = []
    for same in zip(*(r["rows"] for r in runs)):
        successes, episodes = sum(p["successes"] for p in same), sum(p["episodes"] for p in same)
        low, high = wilson_interval(successes, episodes)
        pooled.append({"step": round(sum(p["step"] for p in same) / len(same)),
                       "cpu_min": sum(p["cpu_min"] for p in same) / len(same), "successes": successes,
                       "episodes": episodes, "rate": successes / episodes, "low": low, "high": high})
    return pooled


KNEE = 0.9   # the knee of a curve: the first point at this share of its plateau


def knee(points: list[dict], share: float = KNEE) -> dict:
    """The first point whose rate reaches `share` of the curve's plateau (the mean of its two best points, so
    one lucky evaluation does not set it): where more training stops paying much. profiles.py sets each
    profile's steps from A-S's knee."""
    best = sorted(p["rate"] for p in points)[-2:]
    plateau = sum(best) / len(best)
    return next(p for p in points if p["rate"] >= share * plateau)


def success_by_task(runs: list[dict]) -> str:
    """Each task's successes over every point and seed, "task n/N; ...": which task a configuration loses."""
    totals = {}
    for p in (p for r in runs for p in r["rows"]):
        per_task = p.get("per_task", {})
        for task, n in per_task.items():
            successes, episodes = totals.get(task, (0, 0))
            totals[task] = (successes + n, episodes + p["episodes"] // len(per_task))
    return "; ".join(f"{task.split('/')[-1]} {s}/{e}" for task, (s, e) in totals.items())


def ablation_rows(results: list[dict]) -> list[dict]:
    """One row per configuration, pooled over its seeds; throughput ratios are to the first configuration of
    the same invocation (seeds averaged)."""
    mean = lambda runs, key: sum(r[key] for r in runs) / len(runs)
    grouped = by_config(results)
    base = mean(next(iter(grouped.values())), "samples_per_s")
    rows = []
    for name, runs in grouped.items():
        points, first = pooled_points(runs), runs[0]
        last, best = points[-1], max(points, key=lambda p: p["rate"])
        rows.append({"config": name, "note": first["config"]["note"], "seeds": len(runs),
                     "steps": round(mean(runs, "steps")),
                     "batch_size": first["config"]["batch_size"], "threads": first["config"]["threads"],
                     "samples_per_s": round(mean(runs, "samples_per_s"), 1),
                     "samples_per_cpu_s": round(mean(runs, "samples_per_cpu_s"), 1),
                     "throughput_ratio": round(mean(runs, "samples_per_s") / base, 2),
                     "fraction_of_peak": round(mean(runs, "fraction_of_peak"), 3),
                     "cpu_min": round(last["cpu_min"], 2),
                     "final_success": f"{last['successes']}/{last['episodes']}", "final_rate": round(last["rate"], 3),
                     "final_low": round(last["low"], 3), "final_high": round(last["high"], 3),
                     "final_by_seed": " ".join(f"{r['rows'][-1]['successes']}/{r['rows'][-1]['episodes']}"
                                               for r in runs),
                     "best_success": f"{best['successes']}/{best['episodes']}",
                     "best_at_cpu_min": round(best["cpu_min"], 2),
                     "mean_rate_over_points": round(sum(p["rate"] for p in points) / len(points), 3),
                     "knee_step": knee(points)["step"], "knee_cpu_min": round(knee(points)["cpu_min"], 2),
                     "eval_s_per_episode": round(mean(runs, "eval_s_per_episode"), 3),
                     "success_by_task": success_by_task(runs)})
    return rows


def write_rows(path: Path, rows: list[dict], columns) -> None:
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=columns, extrasaction="ignore")
    writer.writeheader()
    writer.writerows(rows)
    atomic_write_text(path, buffer.getvalue())


def curves_figure(results: list[dict], title: str):
    import matplotlib  # here: the headless backend has to be chosen before pyplot loads
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(10, 5))
    for k, (name, runs) in enumerate(by_config(results).items()):
        color = plt.cm.tab10(k % 10)   # one colour per configuration, levels included
        points = pooled_points(runs)   # measured points only: nothing is drawn before the first evaluation
        seeds = f", {len(runs)} seeds pooled" if len(runs) > 1 else ""
        paradigm = runs[0]["config"]["paradigm"]
        if paradigm in FLAT_REFERENCES:   # trained in seconds: a level, not a curve
            last = points[-1]
            ax.axhline(last["rate"], color=color, linestyle="-.", linewidth=1.5,
                       label=f"{name} ({last['step']} steps, {60 * last['cpu_min']:.0f} CPU-s{seeds})")
            ax.axhspan(last["low"], last["high"], color=color, alpha=0.06, linewidth=0)
            continue
        x = [p["cpu_min"] for p in points]
        style = "--" if paradigm in REFERENCES else "-"
        line, = ax.plot(x, [p["rate"] for p in points], marker="o", linestyle=style, label=name + seeds, lw=2,
                        color=color)
        ax.fill_between(x, [p["low"] for p in points], [p["high"] for p in points], color=line.get_color(),
                        alpha=0.12, linewidth=0)
        for r in runs if len(runs) > 1 else []:   # each seed thin, so the spread between seeds shows
            ax.plot([p["cpu_min"] for p in r["rows"]], [p["rate"] for p in r["rows"]], linestyle=style,
                    color=line.get_color(), alpha=0.35, lw=0.8)
    ax.set_xlabel("training CPU-minutes (pretraining amortised where used)")
    ax.set_ylabel("closed-loop success (Wilson 95% band)")
    ax.set_ylim(-0.02, 1.02)
    ax.set_xlim(left=0)
    ax.set_title(textwrap.fill(title, 90), fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    fig.tight_layout()
    return fig


def run_all(configs: list[LearnConfig], bench: BenchSettings, seeds: list[int], root: Path) -> list[dict]:
    """Every configuration once per seed, each in root/learn/<hash>/ (resuming what is done there)."""
    peaks = {}

    def peak(threads: int) -> float:
        if threads not in peaks:
            before = torch.get_num_threads()
            torch.set_num_threads(threads)
            peaks[threads] = peak_matmul_gflops(torch.device("cpu"), torch.float32, 1024)
            torch.set_num_threads(before)
        return peaks[threads]

    return [run_config(cfg, replace(bench, seed=seed), root, peak) for cfg in configs for seed in seeds]


def write_report(results: list[dict], bench: BenchSettings, seeds: list[int], out: Path) -> None:
    """configs.json, learning.csv, ablation.csv and learning_curves.png under `out`."""
    atomic_write_text(out / "configs.json", json.dumps({"bench": asdict(bench), "seeds": seeds, "configs": [
        runs[0]["config"] for runs in by_config(results).values()]}, indent=2) + "\n")
    write_rows(out / "learning.csv", [row for r in results for row in r["rows"]], CSV_COLUMNS)
    ablation = ablation_rows(results)
    write_rows(out / "ablation.csv", ablation, list(ablation[0]))
    title = (f"{bench.suite}, first {bench.tasks} task(s), {bench.demos_per_task} demos each, {bench.episodes} "
             f"episodes per task and point, {bench.budget_min:g} CPU-min per configuration"
             + (f", seeds {','.join(map(str, seeds))}" if len(seeds) > 1 else ""))
    save_figure(curves_figure(results, title), out / "learning_curves.png")
