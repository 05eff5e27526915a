"""The paper's fourteen findings as functions of the results table (ResultStore.table()).

    verdicts = evaluate_findings(store.table(), numbers=[2, 3, 4, 10])
    write_findings_md(verdicts, "figures/quick/findings.md")
    write_findings_md(verdicts, "figures/quick/findings.md", section="01_representations")  # one part of it

Each finding rests on one or more claims, each a paired difference between two sets of runs with an
expected direction:
  ">0" / "<0"  agrees when the interval excludes 0 on the expected side, contradicts when it excludes 0 on
               the other side, and is unclear otherwise;
  "~0"         (the paper's "comparable", "similar") agrees when the whole interval lies within +-margin,
               contradicts when it lies wholly outside, unclear otherwise;
  ">=0"        (the paper's "no better") agrees when the interval's lower end is above -margin, contradicts
               when the interval lies below 0, unclear otherwise.
Guards come first (`guard`): a claim is "one seed" when its runs share a single seed (no seed-to-seed
spread, so no interval), and a claim on a share of counted trials (success, DCS, IFS: stats.COUNTED) is
"at floor" / "at ceiling" when either side's rate is within 5 points of 0 or 1 (every variant failing, or
every variant succeeding, says nothing about which is better, and "about equal" there is empty). A guarded
claim neither agrees nor contradicts.
The verdict: "reproduced" if every claim agrees, "not reproduced" if any contradicts, "inconclusive"
otherwise, labelled with the guards that fired (e.g. "inconclusive (at floor)"), and "not testable" when
the kit cannot run the experiment (Finding 1) or the table lacks the runs a claim needs (the detail names
them).

Pairing. Two sets of runs are compared over the cells they share: by default a cell is a
(suite, size, action_loss, seed, task) unit, so variants meet the same tasks, seeds and evaluation
episodes (the evaluator seeds episodes identically). The seed is the unit of replication: a claim's
interval comes from its seeds (each seed the mean of its cells), with the episodes' binomial noise as its
least width (stats.py gives the model and why); each statistic says what was paired, e.g. "paired over 3
seeds x 2 tasks x 8 episodes, t over seeds". When one side pools several planning sets (e.g. "V or IF"),
their episodes are pooled per cell first. Run-level values (latency, training cost, FWT/NBT) pair by
(suite, size, action_loss, seed, ...) without the task, so a value repeated on each task row counts once;
they are measured, not binomial, so only the seed guard applies to them.
Success rows come from the main condition unless a finding varies it: eval_perturbations "none", no
planning pretraining, protocol "multitask", data_fraction 1.

The paper calls its integrated paradigm "VLA-OS-I"; the findings use I-I (the better integrated variant
in Table 2) for it unless a function's `integrated` argument says otherwise.
"""
import fcntl
import os
import re
import textwrap
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from vlaos_core.evaluate.bottleneck import BOX_IOU, FLOW_CELLS, FORESIGHT_MAE
from vlaos_core.experiment.results import atomic_write_text
from vlaos_core.report.stats import Difference, compare_units, contrast, unit_cells
from vlaos_core.spec import PARADIGM_PARTS, REPRESENTATIONS

STATUSES = ("reproduced", "not reproduced", "inconclusive", "not testable")
EXPECTATIONS = (">0", "<0", "~0", ">=0")
GUARDS = ("one seed", "at floor", "at ceiling")
FLOOR = 0.05    # a rate (success, DCS, IFS) within 5 points of 0 (or 1) is at the floor (ceiling)
UNIT = ("suite", "size", "action_loss", "seed", "task")
RUN_UNIT = ("suite", "size", "action_loss", "seed")
MAIN = dict(eval_perturbations="none", planning_pretrain=False, protocol="multitask", data_fraction=1.0)
VISUAL = ("V", "IF")


def main_but(*free: str) -> dict:
    """MAIN without the filters on `free` columns: the main condition with those left to vary."""
    return {k: v for k, v in MAIN.items() if k not in free}
REQUIRED_COLUMNS = ("suite", "paradigm", "plans", "size", "action_loss", "seed", "task", "rate",
                    "data_fraction", "eval_perturbations", "planning_pretrain", "protocol")

CLAIMS = {
    1: "Larger VLA models trained on large-scale datasets do not necessarily outperform smaller models trained "
       "from scratch.",
    2: "For Integrated-VLA, implicit planning yields a gain, explicit planning a significant degradation "
       "when trained from scratch.",
    3: "Visually grounded planning representations work better than language planning, with faster "
       "inference and smaller training cost.",
    4: "With multiple planning representations together, Hierarchical-VLA outperforms Integrated-VLA.",
    5: "Integrated-VLA and Hierarchical-VLA outperform ActionOnly-VLA across tasks, and are largely comparable.",
    6: "Integrated-VLA and Hierarchical-VLA benefit similarly from task-planning pretraining.",
    7: "Hierarchical-VLA demonstrates the best generalization ability.",
    8: "Hierarchical-VLA performs better than Integrated-VLA in task planning.",
    9: "Visually grounded planning representations are easier for the low-level policy to follow.",
    10: "The autoregressive language-planning head is the principal cause of its higher training cost and "
        "slower inference.",
    11: "Every VLA paradigm improves with more action-labelled demonstrations (data scalability).",
    12: "Trained from scratch on ~5,000 demonstrations, a larger LLM backbone does not help (keep it at 0.5B).",
    13: "Planning paradigms (I, H) have higher forward transfer than ActionOnly but forget faster.",
    14: "Visually grounded representations give higher forward transfer and slower forgetting than language.",
}

SUMMARIES = {   # each claim in one line, for the tables at a glance
    1: "large pretrained VLAs are not necessarily better than small ones from scratch",
    2: "integrated: implicit planning helps, explicit planning hurts",
    3: "visual plans beat language plans, faster and cheaper",
    4: "with several plans together, H beats I",
    5: "I and H beat A across tasks, and are comparable",
    6: "I and H gain alike from planning pretraining",
    7: "H generalises best under perturbation",
    8: "H decomposes tasks best (DCS)",
    9: "visual plans are easier for the low level to follow (IFS)",
    10: "the language head causes the training cost and latency",
    11: "planning VLAs scale with data",
    12: "a larger backbone stops helping early",
    13: "planning VLAs transfer better (FWT) but forget faster (NBT)",
    14: "visual plans transfer better and forget less than language",
}

PAPER_EVIDENCE = {
    2: "Table 2: I-I - A from +0.7 to +7.3 points over the seven planning sets; I-E - A from -23.3 to +1.5",
    3: "Table 2: V/IF vs L: +5.75 vs +2.0 (I-I), +4.35 vs -2.5 (H); Fig. representation_time: L slowest, costliest",
    4: "Table 2, multi-representation sets: H 71.5-74.2 vs I-I 66.7-73.3 and I-E 42.7-56.7",
    5: "Table 3: I +1.3..+7.3 and H +0.9..+8.2 over A on six benchmarks; I and H within ~2 points",
    6: "Table 3: planning-head pretraining +5.8 (I), +5.6 (H)",
    7: "Table 3, COLOSSEUM all-perturbation: A 6.1, I 6.2, H 7.4",
    8: "Table 4: DCS of H 0.81/0.86/0.94 vs I-I 0.79/0.83/0.92 (L/V/IF)",
    9: "Table 4: IFS of H: L 0.84, V 0.93, IF 0.90",
    10: "Fig. representation_time: the language head has the largest training cost and inference time",
    11: "Fig. data scalability: success rises from 10% to 100% of LIBERO-Long for every paradigm",
    12: "Fig. model scalability: 0.5B best on LIBERO-90; 1.5B-7B lower",
    13: "Table 5: FWT A 0.71, I 0.75, H 0.80; NBT A 0.32, I 0.43, H 0.45",
    14: "Table 6 (I): FWT L 0.72, V 0.74, IF 0.75; NBT L 0.47, V 0.40, IF 0.39",
}


@dataclass(frozen=True)
class Verdict:
    finding: int
    status: str
    statistic: str
    detail: str
    guards: tuple[str, ...] = ()    # the guards that made an inconclusive verdict inconclusive

    def __post_init__(self):
        if self.status not in STATUSES:
            raise ValueError(f"status must be one of {STATUSES}, got {self.status!r}")
        if not set(self.guards) <= set(GUARDS):
            raise ValueError(f"guards must be among {GUARDS}, got {self.guards!r}")

    @property
    def claim(self) -> str:
        return CLAIMS[self.finding]

    @property
    def label(self) -> str:
        """The status with the guards that fired, e.g. "inconclusive (at floor)"."""
        return f"{self.status} ({'; '.join(self.guards)})" if self.guards else self.status

    def __str__(self) -> str:
        return f"Finding {self.finding}: {self.label.upper()}  {self.statistic}"

    def explain(self, width: int = 110) -> str:
        """The verdict, the paper's claim, each statistic on its own line, and the detail, wrapped."""
        lines = [f"Finding {self.finding}: {self.label.upper()}",
                 textwrap.fill(f"claim: {self.claim}", width, initial_indent="  ", subsequent_indent="    ")]
        lines += [f"  {part}" for part in self.statistic.split("; ")]
        lines.append(textwrap.fill(self.detail, width, initial_indent="  ", subsequent_indent="    "))
        return "\n".join(lines)


def guard(seeds: int, rates=()) -> str:
    """The guard that keeps a comparison from deciding a claim, or "": "one seed" with fewer than two seeds,
    "at floor" / "at ceiling" when one of the success `rates` compared is within FLOOR of 0 / 1."""
    if seeds < 2:
        return "one seed"
    if rates and min(rates) <= FLOOR:
        return "at floor"
    if rates and max(rates) >= 1 - FLOOR:
        return "at ceiling"
    return ""


WHY_GUARDED = {"one seed": "a single seed has no seed-to-seed spread, so no interval",
               "at floor": f"a side's rate is within {100 * FLOOR:g} points of 0",
               "at ceiling": f"a side's rate is within {100 * FLOOR:g} points of 100%"}
WHY_UNCLEAR = {">0": "the interval contains 0", "<0": "the interval contains 0",
               ">=0": "the interval reaches past -margin and contains 0", "~0": "the interval is not inside +-margin"}


@dataclass(frozen=True)
class Claim:
    """One comparison a finding rests on: `diff` (a stats.Difference over the cells both sides share), or
    None and what is `missing`."""
    label: str
    expected: str
    diff: Difference | None
    missing: str = ""

    def outcome(self, margin: float) -> str:
        """"missing", a guard (`guard`), or what the interval says: "agrees", "contradicts", "unclear"."""
        if self.diff is None:
            return "missing"
        if guarded := guard(self.diff.seeds, self.diff.means if self.diff.binomial else ()):
            return guarded
        low, high = self.diff.low, self.diff.high
        if self.expected == "~0":
            return "agrees" if -margin <= low and high <= margin else \
                "contradicts" if low > margin or high < -margin else "unclear"
        if self.expected == ">=0":
            return "agrees" if low > -margin else "contradicts" if high < 0 else "unclear"
        sign = 1 if self.expected == ">0" else -1
        return "agrees" if self.diff.sign == sign else "contradicts" if self.diff.sign == -sign else "unclear"


@dataclass(frozen=True)
class Options:
    confidence: float = 0.95
    margin: float = 0.10    # half-width of "comparable" on the success scale (0.10 = 10 points)

    def __post_init__(self):
        if not 0 < self.confidence < 1 or self.margin <= 0:
            raise ValueError(f"Options need 0 < confidence < 1 and margin > 0, got {self}")


def judge(finding: int, claims: list[Claim], options: Options, note: str = "") -> Verdict:
    """Combine the claims' outcomes into a verdict (rules in the module docstring)."""
    outcomes = [c.outcome(options.margin) for c in claims]
    statistic = "; ".join(f"{c.label} = {c.diff}" for c in claims if c.diff is not None) or "no data"
    lines = [f"{c.label} (expected {c.expected}): {o}" + _why(c, o) for c, o in zip(claims, outcomes)]
    guards = ()
    if "missing" in outcomes:
        status = "not testable"
    elif all(o == "agrees" for o in outcomes):
        status = "reproduced"
    elif "contradicts" in outcomes:
        status = "not reproduced"
    else:
        status = "inconclusive"
        guards = tuple(g for g in GUARDS if g in outcomes)
    detail = "; ".join(lines)
    if finding in PAPER_EVIDENCE:
        detail += f". Paper: {PAPER_EVIDENCE[finding]}"
    if note:
        detail += f". {note}"
    return Verdict(finding, status, statistic, detail, guards)


def _why(claim: Claim, outcome: str) -> str:
    if outcome == "missing":
        return f" - {claim.missing}"
    if outcome == "unclear":
        return f" ({WHY_UNCLEAR[claim.expected]})"
    return f" ({WHY_GUARDED[outcome]})" if outcome in GUARDS else ""


def select(table: pd.DataFrame, **filters) -> pd.DataFrame:
    """Rows matching every filter; a tuple or list value means "any of these"."""
    mask = pd.Series(True, index=table.index)
    for column, value in filters.items():
        wanted = list(value) if isinstance(value, (tuple, list)) else [value]
        mask &= table[column].isin(wanted)
    return table[mask]


def _describe(filters: dict) -> str:
    return ", ".join(f"{k}={'|'.join(map(str, v)) if isinstance(v, (tuple, list)) else v}"
                     for k, v in filters.items() if k not in MAIN or MAIN[k] != v)


def _cells(table, value, unit, filters) -> tuple[pd.DataFrame | None, str]:
    """stats.unit_cells of the rows matching `filters`, or None and why not."""
    rows = select(table, **filters)
    if value not in rows.columns or pd.to_numeric(rows[value], errors="coerce").isna().all():
        return None, f"no runs with {value} for {_describe(filters)}"
    return unit_cells(rows.assign(**{value: pd.to_numeric(rows[value], errors="coerce")}), value, unit), ""


def compare(table, label: str, expected: str, a: dict, b: dict, options: Options, value: str = "rate",
            unit=UNIT, base: dict = MAIN) -> Claim:
    """Claim that mean(value | a) - mean(value | b) over shared units is `expected`."""
    if expected not in EXPECTATIONS:
        raise ValueError(f"expected must be one of {EXPECTATIONS}, got {expected!r}")
    cells_a, why_a = _cells(table, value, unit, {**base, **a})
    cells_b, why_b = _cells(table, value, unit, {**base, **b})
    if cells_a is None or cells_b is None:
        return Claim(label, expected, None, why_a or why_b)
    diff = compare_units(cells_a, cells_b, options.confidence)
    return Claim(label, expected, diff, "" if diff is not None else
                 f"{_describe({**base, **a})} and {_describe({**base, **b})} share no {'/'.join(unit)} unit")


def compare_gains(table, label: str, expected: str, a: tuple[dict, dict], b: tuple[dict, dict],
                  options: Options, value: str = "rate", unit=UNIT, base: dict = MAIN) -> Claim:
    """Claim on a difference of differences: (a1 - a0) - (b1 - b0), paired over the units all four share."""
    parts = []
    for weight, filters in zip((1, -1, -1, 1), (*a, *b)):
        cells, why = _cells(table, value, unit, {**base, **filters})
        if cells is None:
            return Claim(label, expected, None, why)
        parts.append((weight, cells))
    diff = contrast(parts, options.confidence)
    return Claim(label, expected, diff, "" if diff is not None else "the two gains share no unit")


def check_table(table) -> pd.DataFrame:
    if not isinstance(table, pd.DataFrame):
        raise TypeError(f"findings need the results table as a pandas DataFrame, got {type(table).__name__}")
    missing = [c for c in REQUIRED_COLUMNS if c not in table.columns]
    if missing:
        raise ValueError(f"results table lacks column(s) {missing}; expected ResultStore.table() output")
    return table


def finding_1(table, options: Options = Options()) -> Verdict:
    check_table(table)
    return Verdict(1, "not testable", "n/a",
                   "needs large VLAs pretrained on large-scale robot data (OpenVLA, pi0, CoT-VLA) fine-tuned on "
                   "the benchmark; the kit is offline and trains every model from scratch. Table 1's sanity "
                   "check (A-S next to the from-scratch DP baseline) is reported by notebook 00 instead")


def finding_2(table, options: Options = Options(), suite: str = "long") -> Verdict:
    check_table(table)
    plans = tuple(p for p in table["plans"].unique() if p != "none")
    return judge(2, [
        compare(table, "I-I - A", ">0", dict(suite=suite, paradigm="I-I", plans=plans),
                dict(suite=suite, paradigm="A"), options),
        compare(table, "I-E - A", "<0", dict(suite=suite, paradigm="I-E", plans=plans),
                dict(suite=suite, paradigm="A"), options),
    ], options, f"success on {suite}, each side's planning sets pooled per (seed, task)")


def finding_3(table, options: Options = Options(), suite: str = "long") -> Verdict:
    check_table(table)
    unit_p, run_p = UNIT + ("paradigm",), RUN_UNIT + ("paradigm",)
    visual, language = dict(suite=suite, plans=VISUAL), dict(suite=suite, plans="L")
    claims = [
        compare(table, "success: V/IF - L (I-I, H)", ">0", {**visual, "paradigm": ("I-I", "H")},
                {**language, "paradigm": ("I-I", "H")}, options, unit=unit_p),
        compare(table, "latency ms: V/IF - L (I-E, H)", "<0", {**visual, "paradigm": ("I-E", "H")},
                {**language, "paradigm": ("I-E", "H")}, options, value="latency_ms", unit=run_p),
        compare(table, "training cost s: V/IF - L", "<0", {**visual, "paradigm": ("I-I", "I-E", "H")},
                {**language, "paradigm": ("I-I", "I-E", "H")}, options, value="training_cost_s", unit=run_p),
    ]
    return judge(3, claims, options, "latency only where planning runs at inference (I-E, H); "
                                     "training cost compares equal step counts in the kit's profiles")


def finding_4(table, options: Options = Options(), suite: str = "long") -> Verdict:
    check_table(table)
    multi = tuple(p for p in table["plans"].unique() if "+" in p)
    unit = UNIT + ("plans",)
    return judge(4, [
        compare(table, f"H - {other} (multi-plan)", ">0", dict(suite=suite, paradigm="H", plans=multi),
                dict(suite=suite, paradigm=other, plans=multi), options, unit=unit)
        for other in ("I-I", "I-E")
    ], options, f"planning sets with two or more representations, paired per set: {', '.join(multi) or 'none'}")


def finding_5(table, options: Options = Options(), plans: str = "L+V+IF", integrated: str = "I-I",
              h_plans: str | None = None) -> Verdict:
    check_table(table)
    h_plans = h_plans or plans
    suites = sorted(select(table, **MAIN, paradigm="H", plans=h_plans)["suite"].unique())
    claims = [
        compare(table, f"{integrated} - A", ">0", dict(paradigm=integrated, plans=plans), dict(paradigm="A"), options),
        compare(table, "H - A", ">0", dict(paradigm="H", plans=h_plans), dict(paradigm="A"), options),
        compare(table, f"H - {integrated}", "~0", dict(paradigm="H", plans=h_plans),
                dict(paradigm=integrated, plans=plans), options),
    ]
    if len(suites) < 2:
        claims.append(Claim("suites covered", ">0", None, f"needs H runs on two or more suites, has {suites}"))
    return judge(5, claims, options, f"{integrated} {plans} and H {h_plans}, pooled over suites "
                                     f"{', '.join(suites) or 'none'}; "
                                     f"comparable = within +-{options.margin:.2f}. The paper's 3D, furniture-assembly, "
                                     "articulated, real-world deformable and dual-arm benchmarks are the kit's `3d`, "
                                     "`assembly`, `articulated`, `deformable` and `dual_arm` tabletop suites, so this "
                                     "tests the claim on those stand-ins")


def finding_6(table, options: Options = Options(), plans: str = "L+V+IF", suite: str = "long",
              integrated: str = "I-I", h_plans: str | None = None) -> Verdict:
    check_table(table)
    base = main_but("planning_pretrain")

    def variant(paradigm, pretrain):
        own_plans = (h_plans or plans) if PARADIGM_PARTS[paradigm].hierarchical else plans
        return dict(suite=suite, paradigm=paradigm, plans=own_plans, planning_pretrain=pretrain)

    claims = [compare(table, f"{p}: pretrained - scratch", ">0", variant(p, True), variant(p, False), options,
                      base=base) for p in (integrated, "H")]
    claims.append(compare_gains(table, f"gain H - gain {integrated}", "~0",
                                (variant("H", True), variant("H", False)),
                                (variant(integrated, True), variant(integrated, False)), options, base=base))
    return judge(6, claims, options, f"planning heads pretrained on the pretrain suite, then fine-tuned on {suite}")


def finding_7(table, options: Options = Options(), perturbations: str = "all", plans: str = "L+V+IF",
              integrated: str = "I-I", h_plans: str | None = None) -> Verdict:
    check_table(table)
    base = {**MAIN, "eval_perturbations": perturbations}
    return judge(7, [
        compare(table, f"H - {other} (perturbed)", ">0", dict(paradigm="H", plans=h_plans or plans),
                dict(paradigm=other, **({} if other == "A" else {"plans": plans})), options, base=base)
        for other in ("A", integrated)
    ], options, f"trained without perturbations, evaluated with eval_perturbations={perturbations!r} (the "
                "kit's seeded COLOSSEUM-style factors)")


def finding_8(table, options: Options = Options(), suite: str = "long", integrated: str = "I-I") -> Verdict:
    check_table(table)
    single = tuple(p for p in table["plans"].unique() if p in REPRESENTATIONS)
    return judge(8, [compare(table, f"DCS: H - {integrated}", ">0", dict(suite=suite, paradigm="H", plans=single),
                             dict(suite=suite, paradigm=integrated, plans=single), options, value="dcs",
                             unit=UNIT + ("plans",))],
                 options, f"DCS = share of subtask starts (the expert's, from evaluation seeds) where the model's "
                          f"plan is correct, paired per planning set, H against {integrated} (I-I by default, as "
                          "Table 4: its heads, which only train, are run at the start state to be judged). "
                          f"Correct: L, the SUBTASK section equals the label's (case, spaces, punctuation "
                          f"ignored); V, the target's box IoU >= {BOX_IOU:g} and the flow's endpoint within "
                          f"{FLOW_CELLS:g} loc cells of the label's; IF, mean absolute pixel error to the true "
                          f"goal frame <= {FORESIGHT_MAE:g} (evaluate/bottleneck.py)")


def finding_9(table, options: Options = Options(), suite: str = "long") -> Verdict:
    check_table(table)
    return judge(9, [compare(table, "IFS (H): V/IF - L", ">0", dict(suite=suite, paradigm="H", plans=VISUAL),
                             dict(suite=suite, paradigm="H", plans="L"), options, value="ifs")],
                 options, "IFS = share of subtask starts from which H's low level, fed the expert's ground-truth "
                          "plans along the episode, completes the subtask (until='subtask'; "
                          "experiment/bottleneck.py)")


def finding_10(table, options: Options = Options(), suite: str = "long") -> Verdict:
    check_table(table)
    if {"latency_ms", "planning_ms"} <= set(table.columns):
        latency, planning = (pd.to_numeric(table[c], errors="coerce") for c in ("latency_ms", "planning_ms"))
        table = table.assign(non_planning_ms=latency - planning)
    unit = RUN_UNIT + ("paradigm",)
    explicit = ("I-E", "H")
    claims = [
        compare(table, "latency ms: L - IF", ">0", dict(suite=suite, paradigm=explicit, plans="L"),
                dict(suite=suite, paradigm=explicit, plans="IF"), options, value="latency_ms", unit=unit),
        _within_run(table, "L: planning ms - rest ms", dict(suite=suite, paradigm=explicit, plans="L"), unit, options),
        compare(table, "training cost s: L - IF", ">0", dict(suite=suite, paradigm=("I-I", "I-E", "H"), plans="L"),
                dict(suite=suite, paradigm=("I-I", "I-E", "H"), plans="IF"), options,
                value="training_cost_s", unit=unit),
    ]
    return judge(10, claims, options, "IF is the non-autoregressive (coarse-to-fine) head; 'planning - rest' "
                                      "asks whether token-by-token generation dominates L's inference time")


def _within_run(table, label, filters, unit, options) -> Claim:
    """Claim that planning_ms exceeds the rest of the latency within the same runs."""
    planning, why = _cells(table, "planning_ms", unit, {**MAIN, **filters})
    rest, why_rest = _cells(table, "non_planning_ms", unit, {**MAIN, **filters})
    if planning is None or rest is None:
        return Claim(label, ">0", None, why or why_rest)
    return Claim(label, ">0", compare_units(planning, rest, options.confidence))


def finding_11(table, options: Options = Options(), suite: str = "long") -> Verdict:
    check_table(table)
    base = main_but("data_fraction")
    claims = []
    for paradigm in sorted(select(table, **base, suite=suite)["paradigm"].unique()):
        fractions = sorted(select(table, **base, suite=suite, paradigm=paradigm)["data_fraction"].unique())
        if len(fractions) < 2:
            continue
        claims.append(compare(table, f"{paradigm}: {fractions[-1]:g} - {fractions[0]:g} of the data", ">0",
                              dict(suite=suite, paradigm=paradigm, data_fraction=fractions[-1]),
                              dict(suite=suite, paradigm=paradigm, data_fraction=fractions[0]),
                              options, unit=UNIT + ("plans",), base=base))
    if not claims:
        claims.append(Claim("data fractions", ">0", None, f"no paradigm on {suite} has runs at two data fractions"))
    return judge(11, claims, options, "largest minus smallest data fraction, per paradigm")


def finding_12(table, options: Options = Options(), suite: str = "pretrain", smallest: str = "S") -> Verdict:
    check_table(table)
    unit = ("suite", "action_loss", "seed", "task", "paradigm", "plans")
    larger = sorted(s for s in select(table, **MAIN, suite=suite)["size"].unique() if s != smallest)
    claims = [compare(table, f"{smallest} - {size}", ">=0", dict(suite=suite, size=smallest),
                      dict(suite=suite, size=size), options, unit=unit) for size in larger]
    if not claims:
        claims.append(Claim("model sizes", ">=0", None, f"no runs on {suite} at a size other than {smallest}"))
    return judge(12, claims, options, f"sizes from scratch on {suite}, paired per paradigm and planning set; "
                                      f"'no better' = the larger size is not ahead by more than "
                                      f"{options.margin:.2f}. The kit's sizes are tiny, so this tests the shape "
                                      "of the claim, not the 0.5B threshold")


def sequential(table: pd.DataFrame) -> pd.DataFrame:
    """The table with every run's replay buffer size (`replay`, samples per earlier task; 0, the Sequential
    baseline Findings 13 and 14 are about, where a run has no replay column: multitask runs, older records)."""
    replay = table["replay"] if "replay" in table.columns else pd.Series(float("nan"), index=table.index)
    return table.assign(replay=pd.to_numeric(replay, errors="coerce").fillna(0.0))


SEQUENTIAL_RUNS = {**MAIN, "protocol": "continual", "replay": 0.0}   # sequential fine-tuning, no experience replay


def finding_13(table, options: Options = Options(), suite: str = "long", plans: str = "L+V+IF",
               integrated: str = "I-I") -> Verdict:
    check_table(table)
    table, base = sequential(table), SEQUENTIAL_RUNS
    claims = [compare(table, f"{metric.upper()}: {p} - A", ">0", dict(suite=suite, paradigm=p, plans=plans),
                      dict(suite=suite, paradigm="A"), options, value=metric, unit=RUN_UNIT, base=base)
              for metric in ("fwt", "nbt") for p in (integrated, "H")]
    return judge(13, claims, options, "sequential fine-tuning over the suite's tasks; higher NBT = more forgetting")


def finding_14(table, options: Options = Options(), suite: str = "long", integrated: str = "I-I") -> Verdict:
    check_table(table)
    table, base = sequential(table), SEQUENTIAL_RUNS
    visual, language = dict(suite=suite, paradigm=integrated, plans=VISUAL), dict(suite=suite, paradigm=integrated,
                                                                                   plans="L")
    return judge(14, [
        compare(table, "FWT: V/IF - L", ">0", visual, language, options, value="fwt", unit=RUN_UNIT, base=base),
        compare(table, "NBT: V/IF - L", "<0", visual, language, options, value="nbt", unit=RUN_UNIT, base=base),
    ], options, f"continual learning with {integrated}; lower NBT = slower forgetting")


FINDINGS = {n: globals()[f"finding_{n}"] for n in range(1, 15)}


def evaluate_findings(table: pd.DataFrame, numbers=None, options: Options = Options()) -> list[Verdict]:
    """Verdicts of the chosen findings (all fourteen by default), each with its default arguments."""
    numbers = list(FINDINGS) if numbers is None else list(numbers)
    unknown = [n for n in numbers if n not in FINDINGS]
    if unknown:
        raise ValueError(f"unknown finding number(s) {unknown}; the paper has findings 1-14")
    return [FINDINGS[n](table, options) for n in numbers]


def findings_markdown(verdicts: list[Verdict], title: str = "Findings", level: int = 1, notes: str = "") -> str:
    """A heading `title` at `level`, optional `notes`, a summary table, then each finding's claim and detail."""
    lines = [f"{'#' * level} {title}", ""] + ([notes, ""] if notes else [])
    lines += ["| Finding | Verdict | Statistic (mean paired difference [interval]) |", "| --- | --- | --- |"]
    lines += [f"| {v.finding} | {v.label} | {v.statistic} |" for v in verdicts]
    lines.append("")
    for v in verdicts:
        lines += [f"{'#' * (level + 1)} Finding {v.finding}: {v.label}", "", f"> {v.claim}", "", v.detail, ""]
    return "\n".join(lines)


SECTION = re.compile(r"<!-- section: (?P<name>[^>]+?) -->\n(?P<body>.*?)<!-- end of section: (?P=name) -->\n",
                     re.DOTALL)
SUMMARY_ROW = re.compile(r"^\| (?P<finding>\d+) \| (?P<verdict>[^|]+) \| (?P<statistic>.*) \|$", re.MULTILINE)


def at_a_glance(parts: dict[str, str]) -> str:
    """One table of every finding judged in any section (finding, the claim in one line, verdict, statistic,
    section), read back from each section's own summary table, in the order of the findings."""
    rows = sorted((int(m["finding"]), name, m["verdict"], m["statistic"])
                  for name, body in parts.items() for m in SUMMARY_ROW.finditer(body))
    lines = ["## At a glance", "", "| finding | the paper's claim, in one line | our verdict | statistic | notebook |",
             "| --- | --- | --- | --- | --- |"]
    lines += [f"| {finding} | {SUMMARIES[finding]} | {verdict} | {statistic} | {name} |"
              for finding, name, verdict, statistic in rows]
    return "\n".join(lines) + "\n"


def sectioned_markdown(parts: dict[str, str]) -> str:
    """A shared findings.md: the table at a glance, then each section's part, sorted by name."""
    text = ("# Findings\n\nOne section per notebook; each notebook rewrites its own section when it runs, and "
            "the table at a glance is made again from every section.\n\n" + at_a_glance(parts) + "\n")
    return text + "".join(f"<!-- section: {name} -->\n{body.rstrip()}\n\n<!-- end of section: {name} -->\n"
                          for name, body in sorted(parts.items()))


def write_findings_md(verdicts: list[Verdict], path, title: str = "Findings", section: str | None = None,
                      notes: str = ""):
    """Write the verdicts as Markdown (a summary table, then each finding's claim and detail), atomically.

    With `section` (e.g. "00_tour"), the file is shared: it holds one part per section, sorted by name, under
    a table of every section's findings at a glance; this call replaces its own part (headed `title`, with
    `notes` under the heading), keeps the others and makes the table again,
    so every notebook of a profile writes its verdicts into one findings.md. The read-modify-write holds an
    exclusive lock on the folder, so two notebooks finishing at once do not lose each other's part. A file
    without sections is replaced whole.
    """
    if not verdicts or not all(isinstance(v, Verdict) for v in verdicts):
        raise ValueError("write_findings_md needs a non-empty list of Verdict")
    if section is None:
        return atomic_write_text(path, findings_markdown(verdicts, title, notes=notes))
    if not isinstance(section, str) or not re.fullmatch(r"[A-Za-z0-9_. -]+", section):
        raise ValueError(f"section must be a name of letters, digits, '_', '.', '-' or spaces, got {section!r}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    folder = os.open(path.parent, os.O_RDONLY)
    try:
        fcntl.flock(folder, fcntl.LOCK_EX)
        old = path.read_text(encoding="utf-8") if path.exists() else ""
        parts = {m["name"]: m["body"] for m in SECTION.finditer(old)}
        parts[section] = findings_markdown(verdicts, title, level=2, notes=notes)
        return atomic_write_text(path, sectioned_markdown(parts))
    finally:
        os.close(folder)  # releases the lock
