"""The committed `quick` results stand on their own: every record comes from the current quick profile (its
steps), and each notebook the manifest lists as finished redraws from the committed records alone, in an
empty runs folder with no trained models, into CSVs identical to the committed ones."""
import json
import shutil

import pytest

from vlaos_core.experiment.profiles import get_profile
from vlaos_core.report import execute, reproduce

FIGURES = reproduce.REPO / "figures" / "quick"
RECORDS = sorted((FIGURES / "records").glob("*.json"))
MANIFEST = json.loads((FIGURES / "manifest.json").read_text()) if (FIGURES / "manifest.json").is_file() else {}
FINISHED = sorted(name for name, entry in MANIFEST.get("notebooks", {}).items() if entry.get("status") == "ok")


def test_every_committed_quick_record_is_of_the_current_quick_profile():
    profile = get_profile("quick")
    assert RECORDS, "figures/quick/records/ holds no records"
    wrong = []
    for path in RECORDS:
        record = json.loads(path.read_text())
        steps = record["config"]["train_steps"]
        steps_allowed = (profile.reference_steps if record["config"]["paradigm"] in ("blind", "oracle", "pixel")
                         else profile.train_steps)
        if record["profile"] != "quick" or steps != steps_allowed:
            wrong.append(f"{path.name}: profile {record['profile']}, {steps} steps (quick: {steps_allowed})")
    assert not wrong, "records of another profile version in figures/quick/records:\n" + "\n".join(wrong)


@pytest.mark.parametrize("name", FINISHED)
def test_a_finished_notebook_redraws_its_csvs_from_the_committed_records_alone(tmp_path, name):
    results = tmp_path / "runs" / "quick" / "results"
    results.mkdir(parents=True)
    for path in RECORDS:
        shutil.copy(path, results / path.name)
    figures = tmp_path / "figures" / "quick"
    outcome = execute.execute_notebook(reproduce.REPO / "notebooks" / f"{name}.ipynb", tmp_path / f"{name}.ipynb",
                                       {"profile": "quick", "runs_dir": str(tmp_path / "runs"),
                                        "figures_dir": str(figures), "use_cache": "only", "jobs": 1})
    assert outcome["status"] == "ok", outcome
    assert not list((tmp_path / "runs").rglob("checkpoint.pt")), "a redraw trained something"
    drawn = sorted(figures.glob("*.csv"))
    assert drawn, f"{name} wrote no CSV"
    for path in drawn:
        assert path.read_bytes() == (FIGURES / path.name).read_bytes(), f"{path.name} differs from the committed one"
