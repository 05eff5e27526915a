"""The planning / policy bottleneck study (paper Table 4, Findings 8 and 9): what a correct plan is, and the
expert's subtask starts with their ground-truth plans.

The paper resets every `long` task to the start of each of its subtasks and scores
    DCS (decomposition score)         the mean over subtasks of "the plan is correct";
    IFS (instruction-following score) the mean over subtasks of "the subtask is executed".
It does not say when a plan is correct (nor does any public code), so the kit defines it per representation,
always against the annotator's own labels for that state (data/annotate.py, the labels the models train on):
    language  the SUBTASK section of the predicted reasoning equals the label's after normalisation (case,
              whitespace and punctuation ignored): the plan names the right next step;
    visual    the target object's box has IoU >= BOX_IOU with the label's box, on the loc grid's cells, AND the
              end-effector flow's endpoint is within FLOW_CELLS cells (Euclidean, on the P x P grid) of the
              label's: the plan finds the object and heads where the expert heads. When the label has no box
              for the target (hidden in that frame) the box test is left out and the flow decides;
    foresight the mean absolute pixel error (frames in [0, 1], at the model's resolution) between the
              predicted and the true goal frame is <= FORESIGHT_MAE, calibrated on rendered expert frames of
              every `long` task (tests/test_bottleneck.py, at 64 px): the true goal frame and its neighbours
              up to 2 control steps away pass, the goal frame of every other subtask fails (at 32 px, two
              seeds a task: at most 0.008 against at least 0.0165).
A model with several representations has a correct plan when each of them is correct.

Where the subtasks start. `subtask_references` replays the scripted expert (data.collect.record_demo) and
annotates its demo (data.annotate.annotate_demo), and keeps, per subtask, the InitState of the demo's
first step in it (the state rollouts.subtask_start_states records, read from the demo so that its labels
come with it) and the labels of every step of that subtask: index j is the expert's j-th step into the
subtask, which is how H's low level is fed ground-truth plans along an IFS episode.

May import: spec, sim, data (this module scores plans and states; the model side is experiment/bottleneck.py).
"""
import re
import string
from dataclasses import dataclass

import numpy as np

from vlaos_core.data.annotate import LANGUAGE_KEYS, AnnotationConfig, annotate_demo
from vlaos_core.data.collect import record_demo
from vlaos_core.data.visual_plan import parse_visual_plan
from vlaos_core.evaluate.rollouts import InitState
from vlaos_core.sim import EnvConfig, Task, get_task, make_env, make_expert

BOX_IOU = 0.5          # the target's predicted box must overlap the label's this much (IoU on grid cells)
FLOW_CELLS = 2.0       # the flow's endpoint may miss the label's by this many grid cells
FORESIGHT_MAE = 0.012  # mean |predicted - true| goal frame in [0, 1] (about 3 of 255 grey levels)

# Longest key first, so "SUBTASK REASONING:" is not read as "SUBTASK:"; \b keeps "TASK:" out of "SUBTASK:".
_KEYS = re.compile(r"\b(" + "|".join(re.escape(k) for k in sorted(LANGUAGE_KEYS, key=len, reverse=True)) + r"):",
                   re.IGNORECASE)
_PUNCTUATION = str.maketrans(string.punctuation, " " * len(string.punctuation))


class BottleneckError(ValueError):
    """A task or a run the bottleneck study cannot score (the message names it and what is expected)."""


@dataclass(frozen=True)
class SubtaskReference:
    """One subtask start of an expert demo with the ground truth of each of the expert's steps in it."""
    init: InitState           # the state the subtask starts from
    target: str               # the subtask's target object (its box is the visual plan's test)
    language: list[str]       # language labels, step j of the subtask at index j
    visual: list[str]         # visual-plan labels (format of data/visual_plan.py)
    goal: np.ndarray          # uint8 [steps, H, W, 3]: the true goal (foresight) frame of each step

    @property
    def subtask(self) -> int:
        return self.init.subtask_start


def subtask_references(task: Task | str, seeds, config: EnvConfig | None = None,
                       annotation: AnnotationConfig | None = None) -> list[SubtaskReference]:
    """Per seed, one SubtaskReference per subtask of the expert's demo (seeds the expert fails are skipped).
    A task of a single subtask has no subtask boundary to reset to: BottleneckError."""
    task = get_task(task) if isinstance(task, str) else task
    if len(task.plan) < 2:
        raise BottleneckError(f"task {task.name} has a single subtask, so no subtask boundaries to reset to; "
                              "the bottleneck study expects multi-subtask tasks (the 'long' suite)")
    config = config or EnvConfig()
    annotation = annotation or AnnotationConfig()
    env = make_env(task, config)
    expert = make_expert(env)
    references = []
    try:
        for seed in seeds:
            demo = record_demo(env, expert, int(seed))
            if demo is None:
                continue
            labels = annotate_demo(env, demo, int(seed), annotation)
            frames = demo["obs"][f"{annotation.camera}_rgb"]
            for k in range(len(task.plan)):
                steps = np.flatnonzero(demo["subtask_index"] == k)
                references.append(SubtaskReference(
                    InitState(task.name, demo["states"][steps[0]], k, int(seed)), task.plan[k].obj,
                    [labels["language"][t] for t in steps], [labels["visual"][t] for t in steps],
                    frames[labels["foresight_index"][steps]]))
    finally:
        env.close()
    return references


# ----------------------------------------------------------------------------- language

def language_sections(text: str) -> dict[str, str]:
    """The language plan's sections by (upper-case) key; keys it lacks are absent."""
    marks = list(_KEYS.finditer(text))
    ends = [m.start() for m in marks[1:]] + [len(text)]
    return {m.group(1).upper(): text[m.end():end].strip() for m, end in zip(marks, ends)}


def normalise(text: str) -> str:
    """Lower case, punctuation dropped, runs of whitespace as one space."""
    return " ".join(text.lower().translate(_PUNCTUATION).split())


def language_correct(predicted: str, truth: str) -> bool:
    """The predicted SUBTASK section names the label's subtask (module docstring); no SUBTASK: wrong."""
    wanted = language_sections(truth).get("SUBTASK")
    if wanted is None:
        raise BottleneckError(f"the ground-truth language plan has no SUBTASK section: {truth[:120]!r}")
    got = language_sections(predicted).get("SUBTASK")
    return got is not None and normalise(got) == normalise(wanted)


# ----------------------------------------------------------------------------- visual

def box_iou(a: tuple[int, int], b: tuple[int, int], P: int) -> float:
    """IoU of two boxes given as (top-left, bottom-right) loc tokens, counted in grid cells (inclusive)."""
    (ar0, ac0), (ar1, ac1) = divmod(a[0], P), divmod(a[1], P)
    (br0, bc0), (br1, bc1) = divmod(b[0], P), divmod(b[1], P)

    def area(r0, c0, r1, c1):
        return max(0, r1 - r0 + 1) * max(0, c1 - c0 + 1)

    inter = area(max(ar0, br0), max(ac0, bc0), min(ar1, br1), min(ac1, bc1))
    union = area(ar0, ac0, ar1, ac1) + area(br0, bc0, br1, bc1) - inter
    return inter / union if union else 0.0


def flow_endpoint_error(predicted: list[int], truth: list[int], P: int) -> float:
    """Distance in grid cells between the two flows' last points; inf when either flow is empty."""
    if not predicted or not truth:
        return float("inf")
    (pr, pc), (tr, tc) = divmod(predicted[-1], P), divmod(truth[-1], P)
    return float(np.hypot(pr - tr, pc - tc))


def visual_correct(predicted: dict, truth: str, target: str, P: int) -> bool:
    """predicted: parse_visual_plan's dict (a model's plan, e.g. Policy.last_plans()["V"]); truth: the label's
    text. Correct when the target's box and the flow's endpoint match (module docstring)."""
    label = parse_visual_plan(truth, P)
    if target in label["bboxes"]:
        box = predicted["bboxes"].get(target)
        if box is None or box_iou(box, label["bboxes"][target], P) < BOX_IOU:
            return False
    return flow_endpoint_error(predicted["flow"], label["flow"], P) <= FLOW_CELLS


# ----------------------------------------------------------------------------- image foresight

def foresight_error(predicted: np.ndarray, truth: np.ndarray) -> float:
    """Mean absolute difference of two uint8 frames [H, W, 3], on the [0, 1] scale."""
    if predicted.shape != truth.shape:
        raise BottleneckError(f"foresight frames differ in shape: predicted {predicted.shape}, true {truth.shape}; "
                              "expected both at the model's resolution")
    return float(np.abs(predicted.astype(np.float32) - truth.astype(np.float32)).mean() / 255.0)


def foresight_correct(predicted: np.ndarray, truth: np.ndarray) -> bool:
    return foresight_error(predicted, truth) <= FORESIGHT_MAE


def plan_verdicts(plans: dict, reference: SubtaskReference, P: int) -> dict[str, bool]:
    """Whether each representation of `plans` (Policy.last_plans' form) is correct at the subtask's start."""
    judges = {"L": lambda p: language_correct(p, reference.language[0]),
              "V": lambda p: visual_correct(p, reference.visual[0], reference.target, P),
              "IF": lambda p: foresight_correct(p, reference.goal[0])}
    return {plan: judges[plan](value) for plan, value in plans.items()}
