"""The kit's style holds: `ruff check` with the rules pyproject.toml's [tool.ruff.lint] selects (no unused
names, no syntax errors, imports sorted, lines at most 120 columns) passes on the package, the tests and the scripts."""
import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def test_ruff_check_passes():
    if importlib.util.find_spec("ruff") is None:
        pytest.skip("ruff is not installed; install the pinned tools with `pip install -r requirements.txt`")
    done = subprocess.run([sys.executable, "-m", "ruff", "check", "vlaos_core", "tests", "scripts"], cwd=REPO,
                          capture_output=True, text=True)
    assert done.returncode == 0, f"ruff check failed:\n{done.stdout}{done.stderr}"
