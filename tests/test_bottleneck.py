"""The bottleneck study: what a correct plan is, on the annotator's real labels, the foresight threshold's
calibration on rendered expert frames, and DCS / IFS of tiny trained runs end to end through their records."""
import math

import numpy as np
import pytest
import torch

from vlaos_core.data.annotate import sentence
from vlaos_core.data.visual_plan import parse_visual_plan
from vlaos_core.evaluate.bottleneck import (
    FORESIGHT_MAE,
    BottleneckError,
    foresight_correct,
    foresight_error,
    language_correct,
    language_sections,
    plan_verdicts,
    subtask_references,
    visual_correct,
)
from vlaos_core.evaluate.rollouts import subtask_start_states
from vlaos_core.experiment.bottleneck import GroundTruthPlans, bottleneck_scores, table4_frame
from vlaos_core.experiment.profiles import get_profile
from vlaos_core.experiment.results import ResultStore
from vlaos_core.experiment.run_folder import load_run, run_folder
from vlaos_core.experiment.runner import EVAL_SEED, run_specs
from vlaos_core.sim import EnvConfig, get_suite
from vlaos_core.spec import ConfigError

PROFILE = get_profile("smoke")
P = 16
SMALL = EnvConfig(image_size=32)
TASK = get_suite("long")[0]   # put the red cube in the bowl, then close the drawer


@pytest.fixture(scope="module")
def references():
    return subtask_references(TASK, [EVAL_SEED, EVAL_SEED + 1], SMALL)


def test_references_start_where_the_expert_starts_each_subtask(references):
    starts = subtask_start_states(TASK, [EVAL_SEED, EVAL_SEED + 1], SMALL)
    assert [(r.init.seed, r.subtask) for r in references] == [(s.seed, s.subtask_start) for s in starts]
    assert all(np.array_equal(r.init.state, s.state) for r, s in zip(references, starts))
    assert [r.target for r in references[:2]] == [sub.obj for sub in TASK.plan]
    for r in references:   # one label per expert step of the subtask, all naming that subtask
        assert len(r.language) == len(r.visual) == len(r.goal) > 2 and r.goal.shape[1:] == (32, 32, 3)
        assert {language_sections(text)["SUBTASK"] for text in r.language} == \
            {sentence(TASK.plan[r.subtask].description)}


def test_a_single_subtask_task_has_no_boundaries_to_reset_to():
    single = next(t for t in get_suite("goal") if len(t.plan) == 1)
    with pytest.raises(BottleneckError, match=f"{single.name} has a single subtask"):
        subtask_references(single, [EVAL_SEED], SMALL)


def test_language_plan_is_judged_by_its_subtask(references):
    first, second = references[0].language[0], references[1].language[0]
    assert language_correct(first, first)
    # the tokenizer's decoding: lower case, other reasoning and moves free to differ
    subtask = language_sections(first)["SUBTASK"]
    loose = f"task: whatever. subtask:  {subtask.lower().rstrip('.')} ! move reasoning: none move: stop"
    assert language_correct(loose, first)
    assert not language_correct(second, first)                               # another subtask
    assert not language_correct(first.replace("red cube", "blue cube"), first)   # the wrong object
    assert not language_correct(first.replace("SUBTASK:", "SUBTASK REASONING:"), first)   # no SUBTASK section


def test_visual_plan_is_judged_by_the_targets_box_and_the_flows_endpoint(references):
    reference = references[0]
    truth = reference.visual[0]
    plan = parse_visual_plan(truth, P)
    assert visual_correct(plan, truth, reference.target, P)
    assert plan_verdicts({"V": plan}, reference, P) == {"V": True}
    other = next(name for name in plan["bboxes"] if name != reference.target)
    wrong_object = {**plan, "bboxes": {reference.target: plan["bboxes"][other]}}
    assert not visual_correct(wrong_object, truth, reference.target, P)
    tl, br = plan["bboxes"][reference.target]
    shift = 3 if tl % P + 3 < P and br % P + 3 < P else -3   # three cells right (or left), same row
    shifted = {**plan, "bboxes": {**plan["bboxes"], reference.target: (tl + shift, br + shift)}}
    assert not visual_correct(shifted, truth, reference.target, P)
    end = plan["flow"][-1]
    far = {**plan, "flow": plan["flow"][:-1] + [end + 3 * P if end + 3 * P < P * P else end - 3 * P]}
    assert not visual_correct(far, truth, reference.target, P)
    assert not visual_correct({**plan, "flow": []}, truth, reference.target, P)


def test_foresight_threshold_passes_the_true_goal_and_fails_every_other_subtasks_goal():
    """The calibration behind FORESIGHT_MAE, at the default 64 px on every `long` task: the true goal frame
    and its neighbours up to 2 control steps away pass, each other subtask's goal frame fails."""
    near, other = [], []
    for task in get_suite("long"):
        refs = subtask_references(task, [EVAL_SEED], EnvConfig())
        for r in refs:
            assert foresight_correct(r.goal[0], r.goal[0])
            near += [foresight_error(r.goal[j], r.goal[0]) for j in (1, 2)]
            other += [foresight_error(o.goal[0], r.goal[0]) for o in refs if o.subtask != r.subtask]
    assert max(near) <= FORESIGHT_MAE < min(other), (max(near), min(other))
    with pytest.raises(BottleneckError, match="differ in shape"):
        foresight_error(np.zeros((32, 32, 3), np.uint8), np.zeros((64, 64, 3), np.uint8))


# ----------------------------------------------------------------------------- tiny trained runs

def tiny_spec(paradigm, plans, **extra):
    return PROFILE.spec("long", paradigm, plans, train_steps=2, batch_size=4, demos_per_task=2, episodes_per_task=1,
                        tasks_per_suite=1, eval_max_steps=10, image_size=32,
                        extra={"image_tokenizer_steps": 2, **extra})


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("runs")
    spec = tiny_spec("H", ("L", "V", "IF"), bottleneck={"seeds": 1})
    (record,), table = run_specs([spec], PROFILE, root=root, progress=False)
    return root, spec, record, table


def test_bottleneck_scores_land_in_the_record_well_formed(trained):
    root, spec, record, table = trained
    (task,) = record.tasks
    metrics = task.metrics
    assert metrics["subtasks"] == len(TASK.plan)   # one seed: one reset point per subtask
    assert 0 <= metrics["plans_correct"] <= metrics["subtasks"] and 0 <= metrics["executed"] <= metrics["subtasks"]
    assert metrics["dcs"] == metrics["plans_correct"] / metrics["subtasks"]
    assert metrics["ifs"] == metrics["executed"] / metrics["subtasks"]
    for name in ("dcs_L", "dcs_V", "dcs_IF"):   # a plan is correct only when all three are
        assert metrics["dcs"] <= metrics[name] <= 1
    assert {"dcs", "ifs"} <= set(table.columns) and table.loc[0, "dcs"] == metrics["dcs"]
    (row,) = table4_frame(table).to_dict("records")   # Table 4 pools the counts
    assert (row["paradigm"], row["plans"], row["subtasks"], row["dcs"], row["ifs"]) == \
        ("H", "L+V+IF", metrics["subtasks"], metrics["dcs"], metrics["ifs"])


def test_the_study_scores_the_model_its_plain_twin_trained(trained):
    root, spec, record, _ = trained
    twin = tiny_spec("H", ("L", "V", "IF"))
    assert spec.training_spec() == twin and run_folder(root, record) == root / "smoke" / "runs" / twin.config_hash()
    assert ResultStore(root / "smoke" / "results").has(twin)   # trained and recorded first, as a perturbed spec's
    assert record.config_hash != twin.config_hash() and "dcs" not in ResultStore(root / "smoke" / "results").load(
        twin).tasks[0].metrics


def test_integrated_implicit_is_judged_on_its_heads_plans_and_has_no_ifs(trained):
    root, spec, record, _ = trained
    source = load_run(run_folder(root, record).parent / tiny_spec("I-I", ("L", "V", "IF")).config_hash())
    policy = source.policy()
    (row,) = bottleneck_scores(policy, [TASK], [EVAL_SEED], SMALL).to_dict("records")
    assert row["subtasks"] == len(TASK.plan) and row["dcs"] == row["plans_correct"] / row["subtasks"]
    assert math.isnan(row["ifs"]) and row["executed"] == 0   # Table 4's "--": I-I never acts on a plan
    assert set(policy.last_plans()) == {"L", "V", "IF"}      # its heads did generate, without acting


def test_bad_requests_are_refused_naming_them(trained):
    root, spec, record, _ = trained
    with pytest.raises(ConfigError, match="needs a paradigm with planning heads .* A has no DCS"):
        tiny_spec("A", (), bottleneck={"seeds": 1})
    with pytest.raises(ConfigError, match=r"BottleneckSettings.seeds=0: expected an integer >= 1"):
        tiny_spec("H", ("L",), bottleneck={"seeds": 0})
    (action_only,), _ = run_specs([tiny_spec("A", ())], PROFILE, root=root, progress=False)
    with pytest.raises(BottleneckError, match="paradigm A has no planning heads"):
        bottleneck_scores(load_run(run_folder(root, action_only)).policy(), [TASK], [EVAL_SEED], SMALL)
    single = next(t for t in get_suite("goal") if len(t.plan) == 1)
    with pytest.raises(BottleneckError, match=f"{single.name} has a single subtask"):
        bottleneck_scores(load_run(run_folder(root, record)).policy(), [single], [EVAL_SEED], SMALL)


def test_ground_truth_plans_are_the_labels_of_the_experts_step(trained):
    root, spec, record, _ = trained
    policy = load_run(run_folder(root, record)).policy()
    refs = subtask_references(TASK, [EVAL_SEED], SMALL)
    feeder = GroundTruthPlans(policy, refs, n_envs=2)
    feeder.reset(2)
    plans = feeder.plans([(refs[0], 0), (refs[1], 5)])
    for plan, labels in (("L", [refs[0].language[0], refs[1].language[5]]),
                         ("V", [refs[0].visual[0], refs[1].visual[5]])):
        ids, mask = plans[plan]
        assert [policy.tokenizer.decode(row[keep]) for row, keep in zip(ids, mask)] == \
            [policy.tokenizer.decode(policy.tokenizer.encode(text)) for text in labels]
    goals = plans["IF"].mul(255).round().byte().permute(0, 2, 3, 1).numpy()
    assert np.array_equal(goals[0], refs[0].goal[0]) and np.array_equal(goals[1], refs[1].goal[5])


def test_scores_over_several_waves_count_every_reset_point(trained):
    root, spec, record, _ = trained
    policy = load_run(run_folder(root, record)).policy()
    (row,) = bottleneck_scores(policy, [TASK.name], [EVAL_SEED, EVAL_SEED + 1], SMALL, max_steps=4,
                               n_envs=1).to_dict("records")   # four reset points, one wave each
    assert row["subtasks"] == 4 and 0 <= row["plans_correct"] <= 4 and 0 <= row["executed"] <= 4
    assert 0 <= row["dcs"] <= 1 and 0 <= row["ifs"] <= 1
