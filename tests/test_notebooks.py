"""Every notebook (00-05) executed top to bottom at profile smoke, as the main job runs them (reproduce's
parameter injection), with runs and figures in a temporary folder: every figure, table and findings section
they promise is written. Plus the committed form: no outputs, the parameters cell first."""
import nbformat
import pandas as pd
import pytest

from vlaos_core.report import execute, reproduce
from vlaos_core.spec import SUITES

NOTEBOOKS = reproduce.REPO / "notebooks"
PARAMETERS = {"profile": "smoke", "seeds": None, "use_cache": True, "jobs": 1, "device": "auto", "launcher": None,
              "runs_dir": "runs", "figures_dir": None}
EXPECTED = {
    "00_tour": ["contact_sheet_spatial.png", "contact_sheet_object.png", "contact_sheet_goal.png",
                "contact_sheet_long.png", "contact_sheet_3d.png", "contact_sheet_assembly.png",
                "contact_sheet_articulated.png", "rollout_strip.png", "annotation_overlay.png", "attention_mask.png",
                "paradigms.png",
                "table1_success.png", "table1.csv", "table1_runs.csv"],
    "01_representations": ["table2_heatmap.png", "representation_time.png", "table2.csv", "table2_runs.csv"],
    "02_paradigms": ["table3_families.csv", "table3_family_differences.csv", "point_cloud.png",
                     "perturbation_factors.png", "generalization.png", "generalization.csv",
                     "planning_pretraining.csv", "planning_pretraining_losses.csv"],
    "03_bottleneck": ["bottleneck_subtask_starts.png", "bottleneck_foresight.png", "table4.csv", "table4_runs.csv"],
    "04_scalability": ["data_fraction_demos.png", "data_scalability.png", "data_scalability.csv",
                       "model_scalability.png", "model_scalability.csv"],
    "05_continual": ["continual_forgetting.png", "continual_matrices.png", "table5_6.csv", "table5_6_runs.csv"],
}


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    """The notebooks, in order, sharing one runs folder (01 reuses 00's demos and its A run on long, 02 and 04
    pick VLA-OS-I and -H from 01's runs, 03 reuses 01's I-I)."""
    root = tmp_path_factory.mktemp("smoke")
    parameters = {"profile": "smoke", "runs_dir": str(root / "runs"), "figures_dir": str(root / "figures"),
                  "use_cache": True}
    outcomes = {name: execute.execute_notebook(NOTEBOOKS / f"{name}.ipynb", root / "executed" / f"{name}.ipynb",
                                                 parameters) for name in EXPECTED}
    return root, outcomes


@pytest.mark.parametrize("name", list(EXPECTED))
def test_notebook_runs_at_smoke_and_writes_its_files(smoke_run, name):
    root, outcomes = smoke_run
    assert outcomes[name]["status"] == "ok", outcomes[name]
    figures = root / "figures"
    for file in EXPECTED[name]:
        assert (figures / file).is_file() and (figures / file).stat().st_size > 0, file
    executed = nbformat.read(root / "executed" / f"{name}.ipynb", as_version=4)
    text = "".join(o.get("text", "") for c in executed.cells if c.cell_type == "code" for o in c.outputs)
    findings = (figures / "findings.md").read_text()
    if name == "00_tour":
        table1 = pd.read_csv(figures / "table1.csv")
        # 4 suites + average, for A and DP and the two references that see no image / the true object positions
        assert len(table1) == 5 * 4 and set(table1.paradigm) == {"A", "DP", "blind", "oracle"}
        learned = table1[table1.paradigm.isin(["A", "DP"])]
        assert learned.paper_success_pct.notna().all() and table1.ours_success_pct.between(0, 100).all()
        assert table1[~table1.paradigm.isin(["A", "DP"])].paper_success_pct.isna().all()   # the paper has no references
        assert learned.swapped_success_pct.between(0, 100).all()   # each model told another task's instruction
        assert "A-S - DP, average over suites:" in text and "Finding 1: NOT TESTABLE" in text
        assert "## Notebook 00: sanity check (Table 1), profile smoke" in findings
    elif name == "01_representations":
        table2 = pd.read_csv(figures / "table2.csv")
        # A, 3 paradigms x 7 plan combinations, the blind and oracle references; smoke runs L+V+IF and the references
        assert len(table2) == 1 + 3 * 7 + 2 and set(table2.paradigm[-2:]) == {"blind", "oracle"}
        assert table2.ours_diff_pp.notna().sum() == 3 + 2
        ran = table2[table2.ours_success_pct.notna() & ~table2.paradigm.isin(["blind", "oracle"])]
        assert ran.swapped_success_pct.between(0, 100).all()   # each learned model told another task's instruction
        for n in (2, 3, 4, 10):
            assert f"Finding {n}: " in text and f"### Finding {n}: " in findings
        assert "## Notebook 00" in findings   # 00's section survives 01's write
    elif name == "02_paradigms":
        families = pd.read_csv(figures / "table3_families.csv")
        assert len(families) == 6 * 3 and set(families.family) <= set(SUITES)   # the paper's six, each a suite
        assert set(families.status) == {"ours"}
        assert families.paper_success_pct.notna().all()
        generalization = pd.read_csv(figures / "generalization.csv")
        assert {"none", "all", "lighting", "camera_pose", "receiver_size"} <= set(generalization.eval_perturbations)
        assert set(generalization.role) == {"A", "I", "H"}
        pretraining = pd.read_csv(figures / "planning_pretraining.csv")
        assert sorted(pretraining.planning_pretrain.unique()) == [False, True] and set(pretraining.role) == {"I", "H"}
        assert "VLA-OS-I: I-" in text and "VLA-OS-H: H " in text and "mean success over 1 seed(s)" in text
        for n in (5, 6, 7):
            assert f"Finding {n}: " in text and f"### Finding {n}: " in findings
    elif name == "04_scalability":
        data = pd.read_csv(figures / "data_scalability.csv")
        assert sorted(data.data_fraction.unique()) == [0.5, 1.0] and set(data.paradigm) == {"A", "I-I", "H"}
        sizes = pd.read_csv(figures / "model_scalability.csv")
        assert set(sizes.paradigm) == {"A", "I-I", "I-E", "H"} and (sizes.parameters > 0).all()
        assert "Finding 11: " in text and "### Finding 12: " in findings
    elif name == "05_continual":
        table = pd.read_csv(figures / "table5_6.csv")
        assert len(table) == 8 and set(table.method) == {"Sequential", "ER"}
        assert table[table.method == "Sequential"].paper_fwt.notna().all() \
            and table[table.method == "ER"].paper_fwt.isna().all()
        assert table[["fwt", "nbt", "auc"]].apply(lambda c: c.between(0, 1)).all().all()
        assert "task order: " in text and "Finding 13: " in text and "### Finding 14: " in findings
    else:
        table4 = pd.read_csv(figures / "table4.csv")
        acting = table4[table4.paradigm.isin(["I-E", "H"])]
        assert set(table4.paradigm) == {"I-E", "H", "I-I"} and table4[table4.paradigm == "I-I"].ifs.isna().all()
        assert (table4.subtasks > 0).all() and table4.dcs.between(0, 1).all() and acting.ifs.between(0, 1).all()
        assert "verdicts: {" in text and "Finding 8: " in text and "### Finding 9: " in findings
        assert {"paper_dcs", "paper_ifs"} <= set(table4.columns)   # smoke's L+V+IF has no paper row: NaN


@pytest.mark.parametrize("name", list(EXPECTED))
def test_notebook_is_committed_without_outputs_with_a_parameters_cell(name):
    nb = nbformat.read(NOTEBOOKS / f"{name}.ipynb", as_version=4)
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert all(not c.outputs and c.execution_count is None for c in code)
    assert code[0].metadata.get("tags") == ["parameters"]
    defaults = {}
    exec(code[0].source, {}, defaults)
    assert defaults == PARAMETERS
    assert nb.cells[0].cell_type == "markdown"
