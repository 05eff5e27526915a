"""Command line: `python -m vlaos_core COMMAND [SUBCOMMAND] [args]`.

Each command lives in the module of its stage; this file only dispatches, so that
importing one stage (e.g. the simulator) never pulls in another (e.g. torch).
Every target is a function `main(argv: list[str]) -> int` that parses its own flags.
"""
import importlib
import sys

COMMANDS = {
    "collect": ("vlaos_core.data.collect", "main_collect", "collect scripted demonstrations into HDF5"),
    "annotate": ("vlaos_core.data.annotate", "main", "add planning annotations to a demo file"),
    "figures": ("vlaos_core.report.benchmark_figures", "main", "contact sheet and annotation overlay PNGs"),
    "bench sim": ("vlaos_core.bench.sim", "main", "expert success and simulator throughput"),
    "bench model": ("vlaos_core.bench.model", "main", "parameter counts, train/infer speed"),
    "bench learn": ("vlaos_core.bench.learn", "main", "closed-loop success against training CPU-minutes"),
    "train": ("vlaos_core.train.cli", "main", "train a VLA-OS model"),
    "eval": ("vlaos_core.experiment.evaluate_run", "main", "evaluate a trained checkpoint"),
    "reproduce": ("vlaos_core.report.reproduce", "main", "the main job"),
}


HELP = ("-h", "--help")


def usage(group: str | None = None) -> str:
    """The command list; for a group ("bench"), only its subcommands."""
    prefix = f"{group} " if group else ""
    lines = [f"usage: python -m vlaos_core {prefix}{'SUBCOMMAND' if group else 'COMMAND'} [args]", "",
             "subcommands:" if group else "commands:"]
    lines += [f"  {name:<14} {help_}" for name, (_, _, help_) in COMMANDS.items() if name.startswith(prefix)]
    return "\n".join(lines)


def main(argv: list[str]) -> int:
    for n_words in (2, 1):
        name = " ".join(argv[:n_words])
        if len(argv) >= n_words and name in COMMANDS:
            module, func, _ = COMMANDS[name]
            return int(getattr(importlib.import_module(module), func)(argv[n_words:]) or 0)
    groups = {name.split()[0] for name in COMMANDS if " " in name}
    group = argv[0] if argv and argv[0] in groups else None
    print(usage(group), file=sys.stderr)
    rest = argv[1:] if group else argv
    if (rest and rest[0] in HELP) or not (rest or group):   # asked for help, or a bare `python -m vlaos_core`
        return 0
    problem = (f"unknown {'subcommand' if group else 'command'} {' '.join(argv[:2])!r}" if rest
               else f"{group} needs a subcommand")
    print(f"\nerror: {problem}", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
