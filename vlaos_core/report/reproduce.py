"""The main job: `python -m vlaos_core reproduce --profile quick [--notebooks 00,01]`.

Executes `notebooks/NN_*.ipynb` top to bottom with nbclient, papermill-style: right after the cell tagged
`parameters` (the notebook's defaults) an injected cell, tagged `injected-parameters`, sets

    profile = "<profile>"; runs_dir = "<runs>"; figures_dir = "<figures>/<profile>"; use_cache = True
    jobs = 1; device = "auto"; launcher = None   # from --jobs, --device, --launcher

(paths relative to the repository, where the kernel runs). The executed copies, outputs and figures inline,
go to `<figures>/<profile>/notebooks/` beside the figures they made (committed for `quick`, so a reader sees
every plot without running anything; the sources in `notebooks/` stay output-free): their text outputs name
no machine's folders (the repository's path is cut from them) and keep only the last state of a progress
bar. The notebooks write their figures, tables and findings into figures_dir. `<figures>/<profile>/manifest.json`
records, per notebook, its status ("running", "ok",
"failed" with the failing cell and error), wall seconds, commit and date, plus the machine; it is
rewritten atomically before and after each notebook, and entries of notebooks not run this time are kept.

What the cells print (each run's log lines, the sweep's progress bar) is echoed to this terminal's stderr as
it arrives, so a notebook that trains for hours is not silent until it ends (`--quiet`: only this runner's
own lines). A failing notebook is reported (which cell, which error) and the next one runs; the exit code is
then 1. Each notebook's own runs are cached in `<runs>/<profile>/`, so rerunning after a kill redoes only what
was not finished (`--no-cache` recomputes everything; `--redraw` trains nothing and fails, naming them, on
runs without a record, so a redraw of committed records can never start hours of training; a profile with
`vlm_pretrain` still prepares its pretrained VLM).
"""
import argparse
import dataclasses
import json
import shutil
import signal
import sys
from datetime import datetime, timezone
from pathlib import Path

from vlaos_core.atomic import atomic_write_text
from vlaos_core.experiment.launch import KINDS, Launcher
from vlaos_core.experiment.profiles import PROFILES
from vlaos_core.paths import relative_to
from vlaos_core.spec import ConfigError

# Only what parsing needs is imported here (`--help` answers at once); the notebook client, git and torch are
# imported by the command itself.
REPO = Path(__file__).resolve().parents[2]
DEFAULT_PROFILE = "quick"


class ReproduceError(ValueError):
    """Bad command-line input (an unknown notebook or profile); the message lists the valid ones."""


def find_notebooks(notebook_dir) -> dict[str, Path]:
    """{"00": notebooks/00_tour.ipynb, ...}: every `NN_*.ipynb`, by its two-digit number."""
    found = {}
    for path in sorted(Path(notebook_dir).glob("[0-9][0-9]_*.ipynb")):
        found[path.name[:2]] = path
    return found


def select_notebooks(available: dict[str, Path], wanted: str | None) -> list[Path]:
    """The notebooks named by "00,01" (all when None), in that order."""
    if not available:
        raise ReproduceError("no notebooks found (expected files named NN_*.ipynb)")
    if wanted is None:
        return list(available.values())
    numbers = [n.strip().zfill(2) for n in wanted.split(",") if n.strip()]
    unknown = [n for n in numbers if n not in available]
    if unknown or not numbers:
        valid = ", ".join(f"{n} ({p.name})" for n, p in available.items())
        raise ReproduceError(f"unknown notebook(s) {unknown or wanted!r}; valid: {valid}")
    return [available[n] for n in numbers]


class Manifest:
    """`<figures>/<profile>/manifest.json`, rewritten atomically on every update."""

    def __init__(self, path: Path, profile: str):
        from vlaos_core.experiment.results import git_commit, machine_info
        self.path = path
        try:
            old = json.loads(path.read_text()) if path.is_file() else {}
        except (OSError, json.JSONDecodeError) as error:
            print(f"warning: {path} is unreadable ({error}); starting a new manifest", file=sys.stderr)
            old = {}
        self.data = {"profile": profile, "commit": git_commit(), "date": _now(), "machine": machine_info(),
                     "notebooks": old.get("notebooks", {}) if old.get("profile") == profile else {}}

    def update(self, name: str, entry: dict) -> None:
        self.data["notebooks"][name] = {"commit": self.data["commit"], "date": _now(), **entry}
        atomic_write_text(self.path, json.dumps(self.data, indent=1) + "\n")


def _portable(path: Path) -> str:
    """The path as a committed manifest names it: relative to the repository when inside it."""
    return relative_to(REPO, path)


def _now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m vlaos_core reproduce", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--profile", default=DEFAULT_PROFILE, help=f"one of {', '.join(PROFILES)} (default "
                                                              f"{DEFAULT_PROFILE})")
    p.add_argument("--notebooks", help="comma-separated notebook numbers, e.g. 00,01 (default: all)")
    p.add_argument("--seeds", help="comma-separated training seeds instead of the profile's, e.g. 3,4,5 (a "
                   "replication): figures then go to FIGURES/<profile>-seeds345/")
    p.add_argument("--runs", default="runs", help="results, checkpoints and demos")
    p.add_argument("--figures", default="figures", help="figures and the executed notebooks go to "
                                                       "FIGURES/<profile>/")
    p.add_argument("--notebook-dir", default=str(REPO / "notebooks"), help="where the NN_*.ipynb files are")
    cache = p.add_mutually_exclusive_group()
    cache.add_argument("--no-cache", action="store_true", help="rerun every experiment instead of reusing records")
    cache.add_argument("--redraw", action="store_true", help="train nothing: redraw the tables and figures from "
                       "the records in RUNS/<profile>/results; a run without a record is an error naming it")
    p.add_argument("--quiet", action="store_true", help="do not echo what the notebooks print (run logs, "
                   "progress bars) to stderr")
    p.add_argument("--cell-timeout", type=int, help="seconds a cell may run (default: no limit)")
    p.add_argument("--jobs", type=int, default=1, help="worker processes for the notebooks' runs (default 1)")
    p.add_argument("--device", default="auto", help="where the runs train and evaluate: auto, cpu, cuda (default auto)")
    p.add_argument("--launcher", choices=KINDS, help="submit each run as a cluster job through submitit: slurm, "
                   "or local (submitit's local executor, the same path without a cluster)")
    p.add_argument("--partition", help="SLURM partition (--launcher slurm)")
    p.add_argument("--gpus-per-job", type=int, help="GPUs of each SLURM job (--launcher slurm; default 0)")
    p.add_argument("--time-min", type=int, help="time limit of each cluster job in minutes (--launcher; default 120)")
    return p


def check_flags(args) -> None:
    """Every numeric and launcher flag, before any work: a ReproduceError naming the flag, its value and what
    is allowed. A cluster flag without the launcher it configures would be ignored, so it is refused."""
    if args.jobs < 1:
        raise ReproduceError(f"--jobs {args.jobs}: expected a number of worker processes >= 1")
    if args.seeds is not None:
        seeds = args.seeds.split(",")
        if not all(s.strip().isdigit() for s in seeds) or len(set(seeds)) != len(seeds):
            raise ReproduceError(f"--seeds {args.seeds!r}: expected distinct integers >= 0, comma-separated, "
                                 "e.g. 3,4,5")
    if args.cell_timeout is not None and args.cell_timeout < 1:
        raise ReproduceError(f"--cell-timeout {args.cell_timeout}: expected seconds >= 1 (leave it out for no limit)")
    if args.gpus_per_job is not None and args.gpus_per_job < 0:
        raise ReproduceError(f"--gpus-per-job {args.gpus_per_job}: expected a number of GPUs >= 0")
    if args.time_min is not None and args.time_min < 1:
        raise ReproduceError(f"--time-min {args.time_min}: expected minutes >= 1")
    for flag, value, needs in (("--partition", args.partition, ("slurm",)),
                               ("--gpus-per-job", args.gpus_per_job, ("slurm",)),
                               ("--time-min", args.time_min, KINDS)):
        if value is not None and args.launcher not in needs:
            raise ReproduceError(f"{flag} {value} configures cluster jobs; expected it with --launcher "
                                 f"{' or '.join(needs)} "
                                 f"(got {'no --launcher' if not args.launcher else args.launcher})")
    if args.launcher == "slurm" and shutil.which("sbatch") is None:
        raise ReproduceError("--launcher slurm: this machine has no SLURM (sbatch is not on PATH); expected a SLURM "
                             "login node, or --launcher local to run the jobs as local processes")


def main(argv: list[str]) -> int:
    args = _parser().parse_args(argv)
    from vlaos_core.experiment.runner import check_device
    from vlaos_core.report.execute import Interrupted, catch_interrupts
    try:
        if args.profile not in PROFILES:
            raise ReproduceError(f"unknown profile {args.profile!r}; valid: {', '.join(PROFILES)}")
        notebooks = select_notebooks(find_notebooks(args.notebook_dir), args.notebooks)
        check_flags(args)
        launcher = None
        if args.launcher:
            given = {"partition": args.partition, "gpus_per_job": args.gpus_per_job, "time_min": args.time_min}
            launcher = Launcher(kind=args.launcher, folder=str(Path(args.runs).resolve() / "jobs"),
                                **{k: v for k, v in given.items() if v is not None})
        check_device(args.device)
    except (ReproduceError, ConfigError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    runs, figures = Path(args.runs).resolve(), Path(args.figures).resolve() / figures_name(args)
    executed_dir = figures / "notebooks"
    # The kernel runs in the repository: paths inside it go in relative, so records name no machine's folders
    parameters = {"profile": args.profile, "runs_dir": _portable(runs), "figures_dir": _portable(figures),
                  "use_cache": "only" if args.redraw else not args.no_cache, "jobs": args.jobs, "device": args.device,
                  "launcher": dataclasses.asdict(launcher) if launcher else None,
                  "seeds": [int(s) for s in args.seeds.split(",")] if args.seeds else None}
    manifest = Manifest(figures / "manifest.json", args.profile)
    handlers = {signum: signal.getsignal(signum) for signum in (signal.SIGINT, signal.SIGTERM)}
    catch_interrupts()
    finished = []   # the notebooks of this invocation that ran to the end, in order
    try:
        return _run_notebooks(notebooks, args, argv, parameters, manifest, finished, runs, figures)
    except Interrupted as interrupt:
        rest = [p for p in notebooks if p not in finished]
        where = "between notebooks"
        if interrupt.notebook is not None:
            where = f"in {interrupt.notebook.stem}" + (f" (cell {interrupt.cell} `{interrupt.cell_source}`)"
                                                     if interrupt.cell is not None else "")
            manifest.update(interrupt.notebook.stem, {"status": "interrupted", "signal": str(interrupt),
                                                      "cell": interrupt.cell,
                                                      "executed": _portable(executed_dir / interrupt.notebook.name)})
        print(f"\n{interrupt} {where}: finished {', '.join(p.stem for p in finished) or 'no notebook'}; every "
              f"finished run's record is kept in {_portable(runs / args.profile / 'results')}, with the executed "
              f"copy so far; resume with: {resume_command(argv, rest or notebooks)}", file=sys.stderr)
        return interrupt.exit_code
    finally:
        for signum, handler in handlers.items():
            signal.signal(signum, handler)


def figures_name(args) -> str:
    """The figures folder of a run: the profile's name, with the seeds when they are not the profile's."""
    return args.profile + (f"-seeds{''.join(s.strip() for s in args.seeds.split(','))}" if args.seeds else "")


def resume_command(argv: list[str], notebooks: list[Path]) -> str:
    """The command line that runs `notebooks` again with the caller's other flags (finished runs are reused)."""
    kept, skip = [], False
    for arg in argv:
        if skip:
            skip = False
        elif arg == "--notebooks":
            skip = True
        elif not arg.startswith("--notebooks="):
            kept.append(arg)
    numbers = ",".join(p.name[:2] for p in notebooks)
    return " ".join(["python -m vlaos_core reproduce", *kept, "--notebooks", numbers])


def _run_notebooks(notebooks, args, argv, parameters, manifest, finished: list, runs: Path, figures: Path) -> int:
    """Execute each notebook into `figures`, reporting as it goes; `finished` gets each that ran to the end."""
    from vlaos_core.report import execute
    executed_dir = figures / "notebooks"
    failed = []
    for path in notebooks:
        out = executed_dir / path.name
        print(f"[{path.stem}] running (profile {args.profile}) ...", file=sys.stderr, flush=True)
        manifest.update(path.stem, {"status": "running", "executed": _portable(out)})
        outcome = execute.execute_notebook(path, out, parameters, args.cell_timeout, None if args.quiet else sys.stderr)
        manifest.update(path.stem, {**outcome, "executed": _portable(out)})
        if outcome["status"] == "ok":
            finished.append(path)
            print(f"[{path.stem}] ok in {outcome['wall_seconds']:.0f} s -> {out}", file=sys.stderr)
        else:
            failed.append(path)
            print(f"[{path.stem}] FAILED in cell {outcome['cell']} `{outcome['cell_source']}`: "
                  f"{outcome['error']}\n  executed copy with the traceback: {out}", file=sys.stderr)
    print(f"\nexecuted notebooks: {executed_dir}\nfigures and manifest: {figures}\nruns: {runs / args.profile}",
          file=sys.stderr)
    if failed:
        print(f"{len(failed)} of {len(notebooks)} notebook(s) failed: {', '.join(p.stem for p in failed)}; "
              f"finished runs keep their records, so after a fix this resumes them: {resume_command(argv, failed)}",
              file=sys.stderr)
        return 1
    return 0
