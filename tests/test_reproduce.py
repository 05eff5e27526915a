"""The main job's runner on two tiny notebooks written here: parameters injected after the `parameters`
cell, executed copies and the manifest written, a failing cell reported with a non-zero exit while the
other notebook still runs, unknown notebooks and profiles rejected with the valid ones listed, a dead kernel and
SIGINT / SIGTERM reported in one line with the command that resumes."""
import json
import signal
import subprocess
import sys
from pathlib import Path

import nbformat
import pytest
from nbformat.v4 import new_code_cell, new_notebook

from vlaos_core.report import reproduce

REPO = Path(__file__).resolve().parents[1]
DEFAULTS = 'profile = "smoke"\nseeds = None\nuse_cache = True\nruns_dir = "runs"\nfigures_dir = None\n'


def write_notebook(path, *sources):
    cells = [new_code_cell(DEFAULTS, metadata={"tags": ["parameters"]})] + [new_code_cell(s) for s in sources]
    nbformat.write(new_notebook(cells=cells), path)


def test_notebooks_run_with_injected_parameters_and_a_failure_is_reported(tmp_path, capsys):
    notebooks = tmp_path / "notebooks"
    notebooks.mkdir()
    write_notebook(notebooks / "00_params.ipynb",
                   "import json, pathlib, vlaos_core\n"
                   "out = pathlib.Path(figures_dir)\nout.mkdir(parents=True, exist_ok=True)\n"
                   "(out / 'seen.json').write_text(json.dumps(dict(profile=profile, runs_dir=runs_dir, "
                   "figures_dir=figures_dir, use_cache=use_cache, seeds=seeds)))")
    write_notebook(notebooks / "01_broken.ipynb", "print('training run 1 of 2')",
                   "raise ValueError('boom in the third cell')", "open('never.txt', 'w')")
    runs, figures = tmp_path / "runs", tmp_path / "figures"
    code = reproduce.main(["--notebook-dir", str(notebooks), "--runs", str(runs), "--figures", str(figures),
                           "--no-cache"])
    assert code == 1
    err = capsys.readouterr().err
    assert "training run 1 of 2\n" in err   # what a cell prints is echoed as it runs
    assert "[01_broken] FAILED in cell 3 `raise ValueError('boom in the third cell')`: ValueError: boom in the " \
           "third cell" in err

    quick = figures / "quick"   # the default profile
    seen = json.loads((quick / "seen.json").read_text())
    assert seen == {"profile": "quick", "runs_dir": str(runs), "figures_dir": str(quick), "use_cache": False,
                    "seeds": None}
    executed = nbformat.read(quick / "notebooks" / "00_params.ipynb", as_version=4)
    assert executed.cells[1].metadata.tags == ["injected-parameters"] \
        and "profile = 'quick'" in executed.cells[1].source
    broken = nbformat.read(quick / "notebooks" / "01_broken.ipynb", as_version=4)
    assert broken.cells[3].outputs[0].output_type == "error" and not broken.cells[4].get("outputs")

    manifest = json.loads((quick / "manifest.json").read_text())
    assert manifest["profile"] == "quick" and manifest["commit"] and "cpu_count" in manifest["machine"]
    ok, failed = manifest["notebooks"]["00_params"], manifest["notebooks"]["01_broken"]
    assert ok["status"] == "ok" and ok["wall_seconds"] > 0 and ok["executed"].endswith("00_params.ipynb")
    assert failed["status"] == "failed" and failed["cell"] == 3
    assert failed["error"] == "ValueError: boom in the third cell"
    assert not list(quick.glob(".*.tmp"))   # atomic writes leave no temp files behind

    assert reproduce.main(["--notebook-dir", str(notebooks), "--runs", str(runs), "--figures", str(figures),
                           "--notebooks", "01", "--quiet"]) == 1
    err = capsys.readouterr().err
    assert "[01_broken] FAILED in cell 3" in err and "training run 1 of 2" not in err

    assert reproduce.main(["--notebook-dir", str(notebooks), "--runs", str(runs), "--figures", str(figures),
                           "--notebooks", "00", "--redraw", "--quiet"]) == 0
    assert json.loads((quick / "seen.json").read_text())["use_cache"] == "only"   # run_specs then trains nothing


def test_unknown_notebook_or_profile_is_rejected_with_the_valid_ones(tmp_path, capsys):
    write_notebook(tmp_path / "00_tour.ipynb", "pass")
    write_notebook(tmp_path / "01_representations.ipynb", "pass")
    common = ["--notebook-dir", str(tmp_path), "--runs", str(tmp_path / "runs"), "--figures", str(tmp_path / "f")]
    assert reproduce.main([*common, "--notebooks", "00,07"]) == 2
    assert "unknown notebook(s) ['07']; valid: 00 (00_tour.ipynb), 01 (01_representations.ipynb)" in \
        capsys.readouterr().err
    assert reproduce.main([*common, "--profile", "laptop"]) == 2
    assert "unknown profile 'laptop'; valid: smoke, quick, full" in capsys.readouterr().err
    assert not (tmp_path / "runs").exists() and not (tmp_path / "f").exists()


@pytest.mark.parametrize("flags, message", [
    (["--cell-timeout", "-5"], "--cell-timeout -5: expected seconds >= 1"),
    (["--cell-timeout", "0"], "--cell-timeout 0: expected seconds >= 1"),
    (["--jobs", "0"], "--jobs 0: expected a number of worker processes >= 1"),
    (["--gpus-per-job", "-1", "--launcher", "local"], "--gpus-per-job -1: expected a number of GPUs >= 0"),
    (["--time-min", "0", "--launcher", "local"], "--time-min 0: expected minutes >= 1"),
    (["--partition", "foo"], "--partition foo configures cluster jobs; expected it with --launcher slurm (got no "
                             "--launcher)"),
    (["--gpus-per-job", "1", "--launcher", "local"], "--gpus-per-job 1 configures cluster jobs; expected it with "
                                                     "--launcher slurm (got local)"),
    (["--time-min", "30"], "--time-min 30 configures cluster jobs; expected it with --launcher slurm or local"),
])
def test_bad_flags_are_refused_by_name_before_any_work(flags, message, tmp_path, capsys):
    write_notebook(tmp_path / "00_tour.ipynb", "open('ran.txt', 'w')")
    common = ["--notebook-dir", str(tmp_path), "--runs", str(tmp_path / "runs"), "--figures", str(tmp_path / "f")]
    assert reproduce.main([*common, *flags]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"error: {message}" or (err.startswith(f"error: {message}") and len(err.splitlines()) == 1)
    assert not (tmp_path / "runs").exists() and not (tmp_path / "f").exists()


def test_slurm_without_sbatch_is_refused(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("PATH", str(tmp_path))   # no sbatch anywhere on it
    write_notebook(tmp_path / "00_tour.ipynb", "pass")
    common = ["--notebook-dir", str(tmp_path), "--runs", str(tmp_path / "runs"), "--figures", str(tmp_path / "f")]
    assert reproduce.main([*common, "--launcher", "slurm"]) == 2
    assert "--launcher slurm: this machine has no SLURM (sbatch is not on PATH)" in capsys.readouterr().err
    assert not (tmp_path / "runs").exists()


def test_the_executed_copy_goes_beside_the_figures_and_names_no_machine_folder(tmp_path, capsys):
    write_notebook(tmp_path / "00_tour.ipynb",
                   "import sys\nfrom vlaos_core.report.reproduce import REPO\n"
                   "print(REPO / 'runs' / 'quick' / 'results')\n"
                   "sys.stderr.write('train 10%\\rtrain 50%\\rtrain 100%\\n')")
    common = ["--notebook-dir", str(tmp_path), "--runs", str(tmp_path / "runs"), "--figures", str(tmp_path / "f"),
              "--quiet"]
    assert reproduce.main([*common, "--profile", "smoke"]) == 0
    executed = nbformat.read(tmp_path / "f" / "smoke" / "notebooks" / "00_tour.ipynb", as_version=4)
    text = "".join(o.get("text", "") for c in executed.cells for o in c.get("outputs", []))
    assert "runs/quick/results\n" in text and str(reproduce.REPO) not in text
    assert "train 100%\n" in text and "train 10%" not in text and "\r" not in text
    capsys.readouterr()


def test_a_dead_kernel_names_its_cell_and_the_command_that_resumes(tmp_path, capsys):
    write_notebook(tmp_path / "00_dies.ipynb", "print('first')", "import os\nos._exit(1)   # the kernel dies")
    common = ["--notebook-dir", str(tmp_path), "--runs", str(tmp_path / "runs"), "--figures", str(tmp_path / "f")]
    assert reproduce.main([*common, "--quiet"]) == 1
    err = capsys.readouterr().err
    assert "[00_dies] FAILED in cell 3 `import os`: DeadKernelError" in err
    assert f"resumes them: python -m vlaos_core reproduce {' '.join(common)} --quiet --notebooks 00" in err
    manifest = json.loads((tmp_path / "f" / "quick" / "manifest.json").read_text())
    assert manifest["notebooks"]["00_dies"]["cell"] == 3


@pytest.mark.parametrize("signum, code", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_a_signal_ends_reproduce_in_one_line_that_says_how_to_resume(tmp_path, signum, code):
    write_notebook(tmp_path / "00_sleeps.ipynb", "print('asleep', flush=True)\nimport time\ntime.sleep(120)")
    write_notebook(tmp_path / "01_after.ipynb", "pass")
    common = ["--notebook-dir", str(tmp_path), "--runs", str(tmp_path / "runs"), "--figures", str(tmp_path / "f")]
    process = subprocess.Popen([sys.executable, "-m", "vlaos_core", "reproduce", *common], cwd=REPO,
                               stderr=subprocess.PIPE, text=True)
    lines = []
    for line in process.stderr:   # wait until the cell runs
        lines.append(line)
        if line.startswith("asleep"):
            break
    process.send_signal(signum)
    lines += process.stderr.readlines()
    assert process.wait(timeout=60) == code
    text = "".join(line for line in lines if "WARNING" not in line)   # the kernel's notice about its TCP transport
    assert "Traceback" not in text and "Error" not in text, text
    name = signal.Signals(signum).name
    last = text.strip().splitlines()[-1]
    assert last.startswith(f"{name} in 00_sleeps (cell 2 `print('asleep', flush=True)`): finished no notebook")
    assert last.endswith(f"resume with: python -m vlaos_core reproduce {' '.join(common)} --notebooks 00,01")
    manifest = json.loads((tmp_path / "f" / "quick" / "manifest.json").read_text())
    assert manifest["notebooks"]["00_sleeps"]["status"] == "interrupted"
    assert (tmp_path / "f" / "quick" / "notebooks" / "00_sleeps.ipynb").is_file()   # what ran is kept


def test_seeds_replace_the_profiles_and_go_to_their_own_figures_folder(tmp_path, capsys):
    write_notebook(tmp_path / "00_seeds.ipynb", "import json, pathlib\nout = pathlib.Path(figures_dir)\n"
                   "out.mkdir(parents=True, exist_ok=True)\n(out / 'seeds.json').write_text(json.dumps(seeds))")
    common = ["--notebook-dir", str(tmp_path), "--runs", str(tmp_path / "runs"), "--figures", str(tmp_path / "f"),
              "--quiet"]
    assert reproduce.main([*common, "--seeds", "3,4,5"]) == 0
    assert json.loads((tmp_path / "f" / "quick-seeds345" / "seeds.json").read_text()) == [3, 4, 5]
    assert json.loads((tmp_path / "f" / "quick-seeds345" / "manifest.json").read_text())["notebooks"]["00_seeds"]
    assert not (tmp_path / "f" / "quick").exists()
    capsys.readouterr()
    assert reproduce.main([*common, "--seeds", "3,x"]) == 2
    assert "--seeds '3,x': expected distinct integers >= 0" in capsys.readouterr().err
