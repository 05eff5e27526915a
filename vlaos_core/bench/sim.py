"""`python -m vlaos_core bench sim`: scripted-expert success per task and suite, and simulator throughput.

Expert success runs with rendering off (the expert reads privileged state), on the plain scenes and, with
--perturbations each, under each perturbation factor at strength 1 and all of them at once; throughput is timed on one
process: env.step alone without rendering, env.step with both 64x64 cameras rendered, one render call, and
whole scripted demonstrations (reset + expert + both cameras every step), and one point cloud (both cameras'
depth, segmentation and colour back-projected, POINTS points farthest-point sampled; sim/pointcloud.py); and the
rendered rate on each suite, over its tasks and on its slowest, beside `spatial`'s (`rate_vs_spatial`,
`slowest_task_vs_spatial`).

Rates are per core: they divide by the CPU time of this process (every thread, the software renderer's
included), so a busy shared machine does not distort them. The `*_wall` twins divide by wall-clock time.
"""
import argparse
import json
import sys
import time

import numpy as np
from tqdm import tqdm

from vlaos_core.sim import EnvConfig, get_suite, list_suites, make_env, make_expert, perturbation_sets

POINTS = 512   # points per cloud in the timing


def run_expert(env, expert, seed: int) -> tuple[bool, int, float, float]:
    """One scripted episode; returns (success, steps, CPU seconds and wall seconds spent inside env.step)."""
    ts = env.reset(seed=seed)
    expert.reset()
    steps, cpu_time, wall_time = 0, 0.0, 0.0
    while not ts.last():
        action = expert.act(ts)
        cpu, wall = time.process_time(), time.perf_counter()
        ts = env.step(action)
        cpu_time += time.process_time() - cpu
        wall_time += time.perf_counter() - wall
        steps += 1
    return env.success(), steps, cpu_time, wall_time


def perturbed_sets(which: str) -> dict[str, dict]:
    """The perturbed scenes --perturbations asks for, beside the plain ones: none, "all" (every factor at
    strength 1), or "each" (every factor alone at strength 1, then all at once)."""
    sets = {label: factors for label, factors in perturbation_sets(1.0).items() if factors}
    return {"none": {}, "all": {"all": sets["all"]}, "each": sets}[which]


def expert_success(suites, episodes: int, progress, perturbations: dict | None = None) -> tuple[dict, float]:
    report, total_steps, total_time = {}, 0, 0.0
    for suite in suites:
        per_task = {}
        for task in get_suite(suite):
            env = make_env(task, EnvConfig(perturbations=perturbations or {}))
            env.render_observations = False
            expert = make_expert(env)
            successes = 0
            for seed in range(episodes):
                ok, steps, seconds, _ = run_expert(env, expert, seed)
                successes += ok
                total_steps += steps
                total_time += seconds
                progress.update(1)
            env.close()
            per_task[task.name] = successes / episodes
        rates = list(per_task.values())
        report[suite] = {"tasks": len(per_task), "expert_success": float(np.mean(rates)),
                         "min_task_success": float(np.min(rates)), "per_task": per_task}
    return report, total_steps / max(total_time, 1e-9)


def rendered_episodes(task, episodes: int):
    """An env of `task` with both 64 px cameras, after one warm-up episode (GL context, caches), and the
    scripted episodes on it: (env, control steps, CPU s and wall s inside env.step, CPU s and wall s in all)."""
    env = make_env(task, EnvConfig(image_size=64, cameras=("agentview", "eye_in_hand")))
    expert = make_expert(env)
    run_expert(env, expert, seed=10_000)
    steps, cpu_time, wall_time = 0, 0.0, 0.0
    cpu, wall = time.process_time(), time.perf_counter()
    for i in range(episodes):
        _, n, step_cpu, step_wall = run_expert(env, expert, seed=10_001 + i)
        steps, cpu_time, wall_time = steps + n, cpu_time + step_cpu, wall_time + step_wall
    return env, steps, cpu_time, wall_time, time.process_time() - cpu, time.perf_counter() - wall


def suite_rates(suites, episodes: int) -> dict:
    """Control steps per CPU second with both cameras rendered, on every task of each suite: the suite's rate
    over all its tasks and its slowest task's (a cloth steps slower than a rope), each divided by `spatial`'s
    rate over all its tasks in the same run (a new family's scenes should step at least half as fast)."""
    pooled, slowest = {}, {}
    for suite in dict.fromkeys(["spatial", *suites]):
        per_task = []
        for task in get_suite(suite):
            env, steps, cpu_time, *_ = rendered_episodes(task, episodes)
            env.close()
            per_task.append((steps, cpu_time))
        pooled[suite] = sum(s for s, _ in per_task) / sum(c for _, c in per_task)
        slowest[suite] = min(s / c for s, c in per_task)
    return {"control_steps_per_s_2cam_64px_by_suite": pooled, "slowest_task_steps_per_s_by_suite": slowest,
            "rate_vs_spatial": {suite: rate / pooled["spatial"] for suite, rate in pooled.items()},
            "slowest_task_vs_spatial": {suite: rate / pooled["spatial"] for suite, rate in slowest.items()}}


def throughput(episodes: int) -> dict:
    """Rendered throughput on a long-horizon task (the heaviest scenes)."""
    env, steps, cpu_time, wall_time, demo_cpu, demo_wall = rendered_episodes(get_suite("long")[-1], episodes)
    renders = 200
    cpu, wall = time.process_time(), time.perf_counter()
    for _ in range(renders):
        env.render("agentview")
    render_cpu, render_wall = time.process_time() - cpu, time.perf_counter() - wall
    clouds = 20
    cpu, wall = time.process_time(), time.perf_counter()
    for seed in range(clouds):
        env.point_cloud(POINTS, seed=seed)
    cloud_cpu, cloud_wall = time.process_time() - cpu, time.perf_counter() - wall
    env.close()
    return {"control_steps_per_s_2cam_64px": steps / cpu_time, "ms_per_render_64px": render_cpu / renders * 1e3,
            f"ms_per_point_cloud_{POINTS}_64px": cloud_cpu / clouds * 1e3,
            f"ms_per_point_cloud_{POINTS}_64px_wall": cloud_wall / clouds * 1e3,
            "demos_per_s": episodes / demo_cpu, "control_steps_per_s_2cam_64px_wall": steps / wall_time,
            "ms_per_render_64px_wall": render_wall / renders * 1e3, "demos_per_s_wall": episodes / demo_wall}


def print_table(result: dict) -> None:
    print(f"{'suite':<10} {'tasks':>5} {'mean':>7} {'min':>7}")
    for suite, r in result["suites"].items():
        print(f"{suite:<10} {r['tasks']:>5} {r['expert_success']:>7.3f} {r['min_task_success']:>7.3f}")
        for name, rate in r["per_task"].items():
            if rate < 0.98:
                print(f"    below 0.98: {name} {rate:.2f}")
    for suite, ratio in result["rate_vs_spatial"].items():
        print(f"{suite:<12} {result['control_steps_per_s_2cam_64px_by_suite'][suite]:8.1f} rendered control steps/s, "
              f"{ratio:.2f}x spatial's; its slowest task {result['slowest_task_vs_spatial'][suite]:.2f}x")
    for key in ("control_steps_per_s_physics", "control_steps_per_s_2cam_64px", "ms_per_render_64px",
                f"ms_per_point_cloud_{POINTS}_64px", "demos_per_s", "control_steps_per_s_2cam_64px_wall",
                "ms_per_render_64px_wall", f"ms_per_point_cloud_{POINTS}_64px_wall", "demos_per_s_wall"):
        print(f"{key:<32} {result[key]:10.2f}")


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="python -m vlaos_core bench sim", description=__doc__)
    parser.add_argument("--episodes-per-task", type=int, default=10, help="seeds 0..K-1 per task")
    parser.add_argument("--suites", nargs="+", default=list_suites(),
                        help=f"subset of {list_suites()}, space- or comma-separated")
    parser.add_argument("--throughput-episodes", type=int, default=5,
                        help="rendered scripted episodes timed for the throughput numbers")
    parser.add_argument("--perturbations", choices=("none", "each", "all"), default="none",
                        help="expert success also under each perturbation factor at strength 1 and all at once "
                             "(each), or under all at once (all)")
    parser.add_argument("--json", action="store_true", help="print the report as one JSON line (last line)")
    args = parser.parse_args(argv)
    if args.episodes_per_task < 1 or args.throughput_episodes < 1:
        parser.error("--episodes-per-task and --throughput-episodes must be >= 1")
    args.suites = [suite for word in args.suites for suite in word.split(",") if suite]
    unknown = [suite for suite in args.suites if suite not in list_suites()]
    if unknown:
        print(f"error: --suites: unknown suite(s) {unknown}; expected some of {list_suites()}", file=sys.stderr)
        return 2
    sets = perturbed_sets(args.perturbations)
    n_episodes = sum(len(get_suite(s)) for s in args.suites) * args.episodes_per_task * (1 + len(sets))
    with tqdm(total=n_episodes, desc="expert episodes", file=sys.stderr) as progress:
        suites, physics_rate = expert_success(args.suites, args.episodes_per_task, progress)
        perturbed = {label: expert_success(args.suites, args.episodes_per_task, progress, factors)[0]
                     for label, factors in sets.items()}
    result = {"suites": suites, "control_steps_per_s_physics": physics_rate, **throughput(args.throughput_episodes),
              **suite_rates(args.suites, args.throughput_episodes)}
    if perturbed:
        result["perturbed"] = perturbed
    if args.json:
        for suite, r in suites.items():
            print(f"{suite}: {r['tasks']} tasks, expert success mean {r['expert_success']:.3f}, "
                  f"min {r['min_task_success']:.3f}")
        for label, report in perturbed.items():
            for suite, r in report.items():
                print(f"{suite} under {label}: expert success mean {r['expert_success']:.3f}, "
                      f"min {r['min_task_success']:.3f}")
        print(json.dumps(result))
    else:
        print_table(result)
        for label, report in perturbed.items():
            print(f"under {label}: " + ", ".join(f"{suite} mean {r['expert_success']:.3f} "
                                                 f"min {r['min_task_success']:.3f}"
                                                  for suite, r in report.items()))
    return 0
