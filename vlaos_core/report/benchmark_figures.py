"""`python -m vlaos_core figures`: the benchmark's figures.

`python -m vlaos_core figures --out figures/benchmark [--image-size 128] [--suites spatial long ...]` writes
`contact_sheet_<suite>.png` per suite, and, for the first task of the `long` suite, `annotation_overlay.png`
(the step whose gripper flow travels farthest), `expert_rollout.png` and `perturbations.png`. Each PNG is
written to a temporary file in the same folder and renamed into place, so a killed run leaves either the old
figure or the new one. An existing figure is never replaced without `--overwrite`. The drawing is
report/viz.py's; this module only parses (it answers --help without loading torch or MuJoCo).
"""
import argparse
import sys
from pathlib import Path

from vlaos_core import paths


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="python -m vlaos_core figures", description=__doc__.split("\n")[0])
    parser.add_argument("--out", default="figures/benchmark", help="output folder")
    parser.add_argument("--image-size", type=int, default=128, help="rendered frame size in pixels")
    parser.add_argument("--suites", nargs="+", default=None, help="suites to sheet (default: all)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--overwrite", action="store_true", help="replace figures already in --out")
    args = parser.parse_args(argv)
    from vlaos_core.report import viz  # matplotlib, torch, MuJoCo: after the arguments parse
    from vlaos_core.sim import get_suite, list_suites, perturbation_sets
    if args.image_size < 16:
        parser.error(f"--image-size must be at least 16 pixels to show anything, got {args.image_size}")
    suites = args.suites or list_suites()
    unknown = sorted(set(suites) - set(list_suites()))
    if unknown:
        parser.error(f"unknown suite(s) {unknown}; expected some of {list_suites()}")
    out = Path(args.out)
    names = [f"contact_sheet_{suite}.png" for suite in suites] + ["annotation_overlay.png", "expert_rollout.png",
                                                                  "perturbations.png"]
    try:
        paths.output_dir("--out", out)
    except paths.PathError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    existing = [name for name in names if (out / name).exists()]
    if existing and not args.overwrite:
        print(f"error: --out {out} already holds {existing}; use another --out, or --overwrite to replace them",
              file=sys.stderr)
        return 2
    for suite in suites:
        print(viz.contact_sheet(suite, out / f"contact_sheet_{suite}.png", args.image_size, args.seed))
    long_task = get_suite("long")[0]
    print(viz.annotation_overlay(long_task, args.seed, None, out / "annotation_overlay.png", args.image_size))
    print(viz.rollout_strip(long_task, args.seed, out / "expert_rollout.png", image_size=args.image_size))
    print(viz.save_figure(viz.perturbation_figure(long_task, perturbation_sets(), args.seed, args.image_size),
                      out / "perturbations.png"))
    return 0
