"""The command line as a whole: help for every command and group, one-line errors for bad names and paths."""
import subprocess
import sys
from pathlib import Path

import pytest

from vlaos_core.__main__ import COMMANDS, main
from vlaos_core.spec import SUITES

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_every_command_has_help(command, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main([*command.split(), "--help"])
    assert exit_info.value.code == 0 and f"usage: python -m vlaos_core {command}" in capsys.readouterr().out


def test_the_bench_group_lists_its_subcommands_and_names_a_wrong_one(capsys):
    for argv in (["bench", "--help"], ["bench", "-h"], ["--help"], []):
        assert main(argv) == 0
        err = capsys.readouterr().err
        assert "bench sim" in err and "bench model" in err and "bench learn" in err and "error" not in err
    assert main(["bench"]) == 2 and capsys.readouterr().err.endswith("error: bench needs a subcommand\n")
    assert main(["bench", "nosuch"]) == 2
    assert capsys.readouterr().err.endswith("error: unknown subcommand 'bench nosuch'\n")
    assert main(["nosuch"]) == 2 and capsys.readouterr().err.endswith("error: unknown command 'nosuch'\n")


def test_bench_sim_names_an_unknown_suite_in_one_line(capsys):
    assert main(["bench", "sim", "--suites", "nosuch", "goal", "--episodes-per-task", "1"]) == 2
    assert capsys.readouterr().err == (f"error: --suites: unknown suite(s) ['nosuch']; expected some of "
                                       f"{list(SUITES)}\n")


def test_annotate_checks_its_file_before_work(tmp_path, capsys):
    for path, message in ((tmp_path, f"file {tmp_path} is a folder; expected a file"),
                          (tmp_path / "absent.hdf5",
                           f"file {tmp_path / 'absent.hdf5'} does not exist; expected a file")):
        assert main(["annotate", str(path)]) == 2
        assert capsys.readouterr().err == f"error: {message}\n"
    assert list(tmp_path.iterdir()) == []


HEAVY = ("torch", "mujoco", "nbclient")   # what a command imports once its flags are parsed, not before


@pytest.mark.parametrize("command", ["reproduce", "eval", "train", "figures", "bench", "bench model", "bench learn"])
def test_help_imports_nothing_heavy(command):
    """`--help` answers at once: parsing imports neither torch nor the simulator nor the notebook client."""
    probe = ("import sys\nfrom vlaos_core.__main__ import main\ntry:\n    main(sys.argv[1:])\nexcept SystemExit:\n"
             f"    pass\nprint([m for m in {HEAVY!r} if m in sys.modules])")
    out = subprocess.run([sys.executable, "-c", probe, *command.split(), "--help"], capture_output=True, text=True,
                         cwd=REPO, check=True).stdout
    assert out.strip().splitlines()[-1] == "[]", out
