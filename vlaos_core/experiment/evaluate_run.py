"""`python -m vlaos_core eval RUN_DIR`: evaluate a trained checkpoint in closed loop, as the harness does.

    python -m vlaos_core eval runs/quick/runs/<config hash> --suite goal --tasks put_red_cube_in_bowl \
        --episodes 16 --perturb lighting=0.5 --video figures/eval --json

RUN_DIR is a folder `python -m vlaos_core train --out` or the experiment runner wrote: checkpoint.pt (its
evaluated weights: the EMA when the run kept one), config.json (the resolved model and data configs) and
tokenizer.json. Episode i of every task starts from seed runner.EVAL_SEED + i, the harness's evaluation
seeds, so the rates compare with its records (which evaluate the run's first `tasks_per_suite` tasks).

--perturb SET: "none", or comma-separated factors of sim.PERTURBATIONS with an optional strength in [0, 1]
(default 1), e.g. "lighting=0.5,distractors"; "all" stands for every factor. Applied at evaluation only,
seeded by the episode seed, as the harness's eval_perturbations.

--instruction-from TASK: every episode is told TASK's instruction instead of its own (success is still its
own task's): a model that reads its instruction then fails, one that acts on the scene alone does not.

--video DIR: one GIF per task of its first episode (seed EVAL_SEED), run again on one environment so that
every control step's agentview frame is rendered (the evaluator renders only when the policy asks for a
chunk). The frame is upscaled to about VIDEO_SIZE pixels, the plan the model acts on is drawn on it (I-E, H:
the visual plan's boxes in red, the end-effector flow in green, the affordance in blue; the foresight image
in the corner) and the instruction and the language plan's first words are written below. The re-run's own
outcome is in the last frame and the JSON (a model batched with other episodes can act slightly differently).
"""
import argparse
import json
import sys

from vlaos_core import paths
from vlaos_core.spec import SUITES, ConfigError

# Only what parsing needs is imported here (`--help` answers at once); the simulator and torch are imported
# by the command itself.


def select_tasks(suite: str, names: str | None, all_tasks: bool) -> list:
    """--tasks a,b (names within the suite, with or without the '<suite>/' prefix) or --all-tasks."""
    from vlaos_core.sim import UnknownTaskError, get_suite
    tasks = get_suite(suite)   # UnknownTaskError lists the valid suites
    slugs = [t.name.split("/", 1)[1] for t in tasks]
    if all_tasks:
        return tasks
    by_slug = dict(zip(slugs, tasks))
    chosen = []
    for name in filter(None, (n.strip() for n in (names or "").split(","))):
        slug = name.removeprefix(f"{suite}/")
        if slug not in by_slug:
            raise UnknownTaskError(f"--tasks: unknown task {name!r} in suite {suite!r}; expected names among "
                                   f"{', '.join(slugs)}")
        chosen.append(by_slug[slug])
    if not chosen:
        raise ConfigError(f"name the tasks to evaluate: --tasks a,b (suite {suite!r} has {', '.join(slugs)}) "
                          "or --all-tasks")
    return list(dict.fromkeys(chosen))


def parse_perturbations(text: str) -> dict:
    """--perturb SET -> {factor: strength}: "none", or "factor[=strength],..." ("all": every factor)."""
    from vlaos_core.sim import PERTURBATIONS
    if text == "none":
        return {}
    factors = {}
    for item in filter(None, (part.strip() for part in text.split(","))):
        name, _, strength = item.partition("=")
        if name != "all" and name not in PERTURBATIONS:
            raise ConfigError(f"--perturb {text!r}: unknown perturbation {name!r}; expected 'none' or factors among "
                              f"{', '.join(PERTURBATIONS)} (or 'all'), each with an optional =strength in [0, 1]")
        try:
            value = float(strength) if strength else 1.0
            valid = 0.0 <= value <= 1.0
        except ValueError:
            valid = False
        if not valid:
            raise ConfigError(f"--perturb {text!r}: strength {strength!r} of {name!r}; expected a number in [0, 1]")
        factors.update(dict.fromkeys(PERTURBATIONS if name == "all" else (name,), value))
    if not factors:
        raise ConfigError(f"--perturb {text!r}: expected 'none' or factors among {', '.join(PERTURBATIONS)}")
    return factors


def rate_row(successes: int, episodes: int) -> dict:
    from vlaos_core.evaluate.metrics import wilson_interval
    low, high = wilson_interval(successes, episodes)
    return {"successes": successes, "episodes": episodes, "rate": successes / episodes, "ci": [low, high]}


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m vlaos_core eval", description="Evaluate a trained checkpoint in "
                                "closed loop on the harness's evaluation seeds (see the module docstring).")
    p.add_argument("run_dir", metavar="RUN_DIR", help="run folder: checkpoint.pt, config.json, tokenizer.json")
    p.add_argument("--suite", required=True, help=f"one of {', '.join(SUITES)}")
    which = p.add_mutually_exclusive_group()
    which.add_argument("--tasks", help="comma-separated task names of the suite, e.g. put_red_cube_in_bowl")
    which.add_argument("--all-tasks", action="store_true", help="every task of the suite")
    p.add_argument("--episodes", type=int, required=True, help="episodes per task (seeds EVAL_SEED + i)")
    p.add_argument("--perturb", default="none", help="'none', or factor[=strength],... of sim.PERTURBATIONS, 'all'")
    p.add_argument("--instruction-from", metavar="TASK", help="tell every episode this task's instruction (a task "
                   "of the suite) instead of its own: does the model read its instruction?")
    p.add_argument("--video", help="folder for one GIF per task of its first episode")
    p.add_argument("--json", action="store_true", help="print the report as one JSON line (last line)")
    p.add_argument("--n-envs", type=int, default=8, help="environments evaluated in lockstep")
    p.add_argument("--max-steps", type=int, help="cap on an episode's control steps (default: the task's budget)")
    return p


def main(argv: list[str]) -> int:
    args = _parser().parse_args(argv)
    import torch

    from vlaos_core.evaluate.rollouts import evaluate, success_table
    from vlaos_core.experiment.run_folder import load_run
    from vlaos_core.experiment.runner import EVAL_SEED
    from vlaos_core.experiment.video import record_first_episode, write_gif
    from vlaos_core.sim import EnvConfig
    try:
        for flag, value, lowest in (("--episodes", args.episodes, 1), ("--n-envs", args.n_envs, 1),
                                    ("--max-steps", args.max_steps, 1)):
            if value is not None and value < lowest:
                raise ConfigError(f"{flag} {value}: expected an integer >= {lowest}")
        tasks = select_tasks(args.suite, args.tasks, args.all_tasks)
        perturbations = parse_perturbations(args.perturb)
        told = None
        if args.instruction_from:
            source = select_tasks(args.suite, args.instruction_from, False)
            if len(source) != 1:
                raise ConfigError(f"--instruction-from {args.instruction_from!r}: expected one task of the suite")
            told = {task.name: source[0].instruction for task in tasks}
        video_dir = paths.output_dir("--video", args.video) if args.video else None
        run = load_run(args.run_dir)
    except ValueError as error:   # ConfigError, PathError, UnknownTaskError, an unreadable checkpoint
        print(f"error: {error}", file=sys.stderr)
        return 2
    cfg = run.model_cfg
    config = EnvConfig(image_size=cfg.image_size, perturbations=perturbations,
                       point_cloud=getattr(cfg, "point_cloud", 0))   # a 3D model observes its clouds
    torch.manual_seed(EVAL_SEED)   # a flow action head samples noise: the same numbers every time
    episodes = evaluate(run.policy(), tasks, args.episodes, n_envs=args.n_envs, seed=EVAL_SEED, config=config,
                        max_steps=args.max_steps, history=cfg.n_hist, instructions=told)
    table = success_table(episodes)
    per_task = {row.task: rate_row(int(row.successes), int(row.episodes)) for row in table.itertuples()}
    report = {"run": str(args.run_dir), "step": run.step, "suite": args.suite, "tasks": per_task,
              "overall": rate_row(int(table["successes"].sum()), int(table["episodes"].sum())),
              "settings": {"paradigm": cfg.paradigm, "plans": list(getattr(cfg, "plans", ())),   # DP: none
                           "size": getattr(cfg, "size", None),
                           "episodes_per_task": args.episodes, "seed": EVAL_SEED, "perturb": args.perturb,
                           "perturbations": perturbations, "instruction_from": args.instruction_from,
                           "n_envs": args.n_envs, "max_steps": args.max_steps,
                           "history": cfg.n_hist, "image_size": cfg.image_size}}
    if video_dir:
        report["videos"] = {}
        for task in tasks:
            frames, success = record_first_episode(run, task, config, args.max_steps)
            path = write_gif(video_dir / f"{task.name.replace('/', '-')}.gif", frames)
            report["videos"][task.name] = {"path": str(path), "seed": EVAL_SEED, "frames": len(frames),
                                           "success": success}
    print_table(report)
    if args.json:
        print(json.dumps(report))
    return 0


def print_table(report: dict) -> None:
    settings = report["settings"]
    told = settings["instruction_from"]
    print(f"{report['run']} (step {report['step']}): suite {report['suite']}, {settings['episodes_per_task']} "
          f"episodes per task from seed {settings['seed']}, perturbations {settings['perturb']}"
          + (f", every episode told {told}'s instruction" if told else ""))
    print(f"{'task':<36} {'successes':>9} {'rate':>6}  95% interval (Wilson)")
    rows = [*report["tasks"].items(), ("overall", report["overall"])]
    for name, row in rows:
        low, high = row["ci"]
        print(f"{name:<36} {row['successes']:>4} / {row['episodes']:<3} {row['rate']:>6.2f}  [{low:.2f}, {high:.2f}]")
    for name, video in report.get("videos", {}).items():
        print(f"video {name}: {video['path']} ({video['frames']} frames, "
              f"{'success' if video['success'] else 'failure'})")
