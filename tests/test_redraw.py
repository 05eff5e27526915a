"""The committed `quick` results stand on their own: every record comes from the current quick profile (its
steps), and each notebook the manifest lists as finished redraws from the committed records alone, in an
empty runs folder with no trained models, into CSVs identical to the committed ones."""
import json
import shutil

import pytest

from vlaos_core.experiment.profiles import get_profile
from vlaos_core.report import execute, reproduce

# Each committed folder of the quick profile and the training seeds it was run with (None: the profile's).
FOLDERS = {"quick": None, "quick-seeds345": [3, 4, 5]}


def records(folder: str) -> list:
    return sorted((reproduce.REPO / "figures" / folder / "records").glob("*.json"))


def finished(folder: str) -> list[tuple[str, str]]:
    path = reproduce.REPO / "figures" / folder / "manifest.json"
    manifest = json.loads(path.read_text()) if path.is_file() else {}
    return [(folder, name) for name, entry in sorted(manifest.get("notebooks", {}).items())
            if entry.get("status") == "ok"]


@pytest.mark.parametrize("folder", FOLDERS)
def test_every_committed_quick_record_is_of_the_current_quick_profile(folder):
    profile = get_profile("quick")
    assert records(folder), f"figures/{folder}/records/ holds no records"
    assert finished(folder), f"figures/{folder}/manifest.json lists no finished notebook to redraw"
    wrong = []
    for path in records(folder):
        record = json.loads(path.read_text())
        steps = record["config"]["train_steps"]
        paradigm = record["config"]["paradigm"]
        steps_allowed = (profile.reference_steps if paradigm in ("blind", "oracle", "pixel")
                         else profile.baseline_steps if paradigm == "DP" else profile.train_steps)
        if record["profile"] != "quick" or steps != steps_allowed:
            wrong.append(f"{path.name}: profile {record['profile']}, {steps} steps (quick: {steps_allowed})")
    assert not wrong, f"records of another profile version in figures/{folder}/records:\n" + "\n".join(wrong)


@pytest.mark.parametrize("folder,name", [pair for folder in FOLDERS for pair in finished(folder)])
def test_a_finished_notebook_redraws_its_csvs_from_the_committed_records_alone(tmp_path, folder, name):
    results = tmp_path / "runs" / "quick" / "results"
    results.mkdir(parents=True)
    for path in records(folder):
        shutil.copy(path, results / path.name)
    figures = tmp_path / "figures" / folder
    parameters = {"profile": "quick", "seeds": FOLDERS[folder], "runs_dir": str(tmp_path / "runs"),
                  "figures_dir": str(figures), "use_cache": "only", "jobs": 1}
    outcome = execute.execute_notebook(reproduce.REPO / "notebooks" / f"{name}.ipynb", tmp_path / f"{name}.ipynb",
                                       parameters)
    assert outcome["status"] == "ok", outcome
    assert not list((tmp_path / "runs").rglob("checkpoint.pt")), "a redraw trained something"
    drawn = sorted(figures.glob("*.csv"))
    assert drawn, f"{name} wrote no CSV"
    for path in drawn:
        committed = reproduce.REPO / "figures" / folder / path.name
        assert path.read_bytes() == committed.read_bytes(), f"{folder}/{path.name} differs from the committed one"
