"""`python -m vlaos_core bench learn`: closed-loop success against training CPU-minutes.

    python -m vlaos_core bench learn --suite goal --budget-min 5 --config '{"name": "shift4", "data": {"shift": 4}}'
    python -m vlaos_core bench learn --suite goal --budget-min 5 --compare @figures/learning/configs.json --json

Each configuration is trained on the suite's first `--tasks` tasks for a budget of training CPU-minutes and
evaluated in closed loop at `--evals` points along the way, every point on the same evaluation seeds
(experiment.EVAL_SEED + i), so the curves of one invocation are paired. `--compare` runs several
configurations in one invocation: their ratios come from one machine in one state. `--seeds 0,1,2` trains each
configuration once per seed (one seed is not a number: seeds of one pixel policy span 34-74% here); the
ablation and the figure pool them, learning.csv keeps every seed's points.

CPU time, not wall time: a curve's x axis is the process's CPU seconds (all threads) spent in training, so a
shared machine does not bend it and a 2-thread configuration pays for both threads. The number of steps
that fits the budget is measured first (a few timed steps on a copy of the model); the learning-rate
schedule then spans exactly those steps. A configuration that starts from the caption-pretrained VLM adds
the pretraining's CPU time divided by `--amortise-over` (the runs that share one pretrained VLM) to its axis.

A configuration is a JSON object; every key but `name` is optional:
    name         label of the curve
    note         what it changes (a column of ablation.csv)
    paradigm, plans, size, action_loss    as in RunSpec (defaults A, "", S, l1)
    batch_size   per step (default 16, the old quick profile's)
    threads      torch CPU threads for this configuration (default 1)
    model        VLAConfig overrides, e.g. {"chunk": 16}
    train        TrainConfig overrides, e.g. {"lr": 1e-3, "ema": 0.999}
    data         DatasetConfig overrides, e.g. {"shift": 4, "action_key": "abs_actions"}
    policy       Policy options, e.g. {"execute": 4}
    vlm_pretrain {"demos_per_task": N, "steps": N}: start from the VLM caption-pretrained on the pretrain suite
    demo_noise   DART noise injected while collecting the demonstrations (labels stay the expert's)
    steps        train this many steps instead of what the CPU budget buys (a cheap reference's 3,000)

References. `--references` (or `--references blind,pixel`) adds the reference policies (model/reference.py)
to the same invocation, after the configurations, on the kit's recipe (profiles.RECIPE, quick's batch): `blind`
(pose, gripper, task index) and `oracle` (+ the simulator's object positions) for REFERENCE_STEPS steps, which
they need only seconds for, and `pixel` (+ a conv net with spatial-softmax keypoints per camera) for the CPU
budget, as the configurations: the bar a VLA's curve is read against at equal training CPU.

Outputs under --out: learning.csv (a row per configuration x evaluation point), ablation.csv (a row per
configuration: throughput and its ratio to the first configuration, final and best success with Wilson
intervals, mean success over the points, the knee: the first point at 90% of the plateau), learning_curves.png
(success against CPU-minutes with Wilson 95% bands; the blind and oracle references as levels across it),
configs.json (the bench settings and each resolved
configuration). Each configuration trains in --root/learn/<hash of its settings>/ (checkpoint, metrics,
progress.json), so a killed bench resumes: a configuration's finished points are kept and its training resumes
from its checkpoint; the same settings under another name reuse them. The last
line of stdout is one JSON object.

This module is the command line (it answers --help without loading torch or MuJoCo); the settings are
bench/learn_config.py's, the training, evaluation and report of the curves bench/curves.py's.
"""
import argparse
import json
import sys
from dataclasses import asdict
from pathlib import Path

from vlaos_core.bench.learn_config import BenchSettings, config_list, distinct, reference_configs, seed_list
from vlaos_core.spec import REFERENCES


def _parser() -> argparse.ArgumentParser:
    d = BenchSettings()
    p = argparse.ArgumentParser(prog="python -m vlaos_core bench learn", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    which = p.add_mutually_exclusive_group()
    which.add_argument("--config", help="one configuration (JSON object, or @file)")
    which.add_argument("--compare", nargs="+", help="several configurations (JSON objects, or @file with a list)")
    p.add_argument("--references", nargs="?", const=",".join(REFERENCES), metavar="NAMES",
                   help=f"also run the reference policies (default all: {','.join(REFERENCES)}) in this invocation")
    p.add_argument("--suite", default=d.suite)
    p.add_argument("--tasks", type=int, default=d.tasks, help="the suite's first N tasks")
    p.add_argument("--demos-per-task", type=int, default=d.demos_per_task)
    p.add_argument("--image-size", type=int, default=d.image_size)
    p.add_argument("--budget-min", type=float, default=d.budget_min, help="training CPU-minutes per configuration")
    p.add_argument("--evals", type=int, default=d.evals, help="evaluation points along the way")
    p.add_argument("--episodes", type=int, default=d.episodes, help="episodes per task and evaluation point")
    p.add_argument("--eval-max-steps", type=int, help="cap on an episode's control steps (default: the task's)")
    p.add_argument("--n-envs", type=int, default=d.n_envs)
    p.add_argument("--seeds", "--seed", default=str(d.seed),
                   help="training seed(s), comma-separated: each configuration trains once per seed, pooled in "
                        "ablation.csv and the figure (the evaluation episodes are the same for every seed)")
    p.add_argument("--amortise-over", type=int, default=d.amortise_over,
                   help="runs that share one pretrained VLM (its CPU time is divided by this)")
    p.add_argument("--probe-steps", type=int, default=d.probe_steps, help="timed steps that size the budget")
    p.add_argument("--root", default="runs", help="demos, pretrained VLMs and the configurations' training folders")
    p.add_argument("--out", default="runs/learn/report", help="learning.csv, ablation.csv, learning_curves.png, "
                                                               "configs.json")
    p.add_argument("--json", action="store_true", help="print the report as JSON on the last line")
    return p


def main(argv: list[str]) -> int:

    parser = _parser()
    args = parser.parse_args(argv)
    bench = BenchSettings(suite=args.suite, tasks=args.tasks, demos_per_task=args.demos_per_task,
                          image_size=args.image_size, budget_min=args.budget_min, evals=args.evals,
                          episodes=args.episodes, eval_max_steps=args.eval_max_steps, n_envs=args.n_envs,
                          amortise_over=args.amortise_over, probe_steps=args.probe_steps)
    try:
        seeds = seed_list(args.seeds)
        for name in ("tasks", "demos_per_task", "evals", "episodes", "n_envs", "amortise_over", "probe_steps"):
            if getattr(bench, name) < 1:
                raise ValueError(f"--{name.replace('_', '-')}={getattr(bench, name)}: expected an integer >= 1")
        if not bench.budget_min > 0:
            raise ValueError(f"--budget-min={bench.budget_min}: expected a positive number of CPU-minutes")
        given = [args.config] if args.config else args.compare or ([] if args.references else ['{"name": "default"}'])
        configs = config_list(given)
        if args.references:
            configs = distinct(configs + reference_configs(args.references))
        from vlaos_core.bench import curves  # torch, MuJoCo: once the plain arguments are checked
        from vlaos_core.sim import get_suite
        n_tasks = len(get_suite(bench.suite))   # an unknown suite is named here
        if bench.tasks > n_tasks:
            raise ValueError(f"--tasks={bench.tasks}: suite {bench.suite!r} has {n_tasks} tasks")
        for cfg in configs:
            curves.resolved_configs(cfg, bench)
        results = curves.run_all(configs, bench, seeds, Path(args.root))
    except ValueError as error:   # a bad configuration, ConfigError, DatasetError, UnknownTaskError
        print(f"error: {error}", file=sys.stderr)
        return 2
    curves.write_report(results, bench, seeds, Path(args.out))
    for r in results:
        last = r["checkpoints"][-1]
        print(f"{r['name']:<24} seed {r['seed']} {r['steps']:>6} steps  {r['samples_per_s']:>7.1f} samples/s  "
              f"{r['samples_per_cpu_s']:>7.1f} per CPU-s  {100 * r['fraction_of_peak']:>5.1f}% of peak  "
              f"final {last['successes']}/{last['episodes']} [{last['low']:.2f}, {last['high']:.2f}]")
    if args.json:
        print(json.dumps({"bench": asdict(bench), "seeds": seeds,
                          "configs": [{k: v for k, v in r.items() if k != "rows"} for r in results]}, default=float))
    return 0
