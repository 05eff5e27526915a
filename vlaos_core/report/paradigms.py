"""Notebook 02's tables and figures (Table 3, Fig. 5a): the paradigms across benchmark families, under
perturbation, and after planning pretraining; and the choice of VLA-OS-I and VLA-OS-H from Table 2's runs.

    chosen, why = choose_variants(table2_runs)       # {"I": ("I-I", "L+IF"), "H": ("H", "L+V+IF")}, and why
    chosen, why = chosen_from_runs(profile, runs_dir)   # the same, from notebook 01's cached records
    frame = families_frame(table, chosen)            # Table 3's benchmark rows; a family without runs says so
    frame = family_differences_frame(table, chosen)  # Finding 5's paired comparisons on each family alone
    frame = generalization_frame(table, chosen)      # success per perturbation factor and paradigm
    fig = generalization_figure(frame)               # one bar group per factor
    frame = pretraining_frame(table, chosen)         # scratch vs planning-pretrained, per paradigm
    frame = pretraining_losses_frame(table, chosen)  # the same runs' final training losses (not the paper's metric)
"""
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from vlaos_core.experiment.profiles import Profile
from vlaos_core.experiment.results import ResultStore, records_table
from vlaos_core.report.findings import MAIN, Options, compare, main_but, select
from vlaos_core.report.paper_numbers import PAPER
from vlaos_core.report.plots import COLORS, variant_label, whiskers
from vlaos_core.report.stats import success_summary

# The paper's benchmark families (Table 3) by the kit's names; the paper's benchmark in parentheses.
FAMILIES = {"long": "LIBERO-Long (2D)", "3d": "The COLOSSEUM (3D)", "deformable": "deformable (real world)",
            "assembly": "FurnitureBench (assembly)", "articulated": "DexArt (dexterous, articulated)",
            "dual_arm": "PerAct2 (dual arm)"}
DEFAULT = {"I": ("I-I", "L+V+IF"), "H": ("H", "L+V+IF")}   # with no Table 2 runs: the paper's three together
ROLES = ("A", "I", "H")


def choose_variants(table: pd.DataFrame, suite: str = "long") -> tuple[dict, str]:
    """VLA-OS-I (the best integrated variant, I-I or I-E, over every planning set) and VLA-OS-H (the best
    H planning set) by mean success over seeds and tasks on `suite`'s main runs, as the paper picks them from
    Table 2; ties go to L+V+IF, then to I-I. No runs of a role: the default (L+V+IF). A choice among several variants
    is made on the same runs that later compare I and H with A, so those comparisons favour the chosen
    variants (the best of several noisy means): the text says so then. -> (choice, what it rests on)."""
    rows = select(table, suite=suite, **MAIN)
    chosen, lines, picked = dict(DEFAULT), [], False
    for role, paradigms in (("I", ("I-I", "I-E")), ("H", ("H",))):
        candidates = select(rows, paradigm=paradigms)
        if candidates.empty:
            lines.append(f"VLA-OS-{role}: no Table 2 runs on {suite}; using {' '.join(DEFAULT[role])}")
            continue
        means = candidates.groupby(["paradigm", "plans"])["rate"].mean()
        ties = [key for key in means.index if means[key] == means.max()]
        best = min(ties, key=lambda key: (key[1] != "L+V+IF", key[0] != "I-I"))   # ties: L+V+IF, then I-I
        chosen[role] = best
        seeds = candidates["seed"].nunique()
        runners_up = ", ".join(f"{' '.join(k)} {100 * v:.1f}%"
                               for k, v in means.drop(best).sort_values(ascending=False).head(2).items())
        lines.append(f"VLA-OS-{role}: {' '.join(best)} ({100 * means[best]:.1f}% mean success over {seeds} seed(s)"
                     + (f"; next: {runners_up})" if runners_up else "; the only candidate)"))
        picked |= len(means) > 1   # a choice among several: the selection bias below
    if picked:
        lines.append(f"The choice is the best of several noisy means on the same `{suite}` runs that compare I and H "
                     f"with A there, so a 'reproduced' I - A or H - A on `{suite}` is optimistic.")
    return chosen, "\n".join(lines)


def chosen_from_runs(profile: Profile, runs_dir) -> tuple[dict, str]:
    """choose_variants on the profile's Table 2 runs (notebook 01's) that have a record under runs_dir."""
    store = ResultStore(Path(runs_dir) / profile.name / "results")
    records = [store.read(store.path_for(spec)) for spec in profile.representation_grid() if store.has(spec)]
    return choose_variants(records_table(records))


def _variants(chosen: dict) -> dict:
    return {"A": ("A", "none"), **chosen}


def _summary(rows: pd.DataFrame, chosen: dict, by: list[str]) -> pd.DataFrame:
    """success_summary per role (A / I / H) x `by`, for the chosen variants' rows."""
    parts = []
    for role, (paradigm, plans) in _variants(chosen).items():
        mine = select(rows, paradigm=paradigm, plans=plans)
        if len(mine):
            parts.append(success_summary(mine, by).assign(role=role, variant=variant_label(paradigm, plans)))
    return pd.concat(parts, ignore_index=True) if parts else pd.DataFrame(columns=[*by, "role", "rate"])


def families_frame(table: pd.DataFrame, chosen: dict) -> pd.DataFrame:
    """Table 3's benchmark rows: each family x A / I / H, our success [95% CI] beside the paper's; a family
    without runs reads "not run"."""
    ours = _summary(select(table, **MAIN), chosen, ["suite"])
    rows = []
    for family, name in FAMILIES.items():
        for role in ROLES:
            row = {"family": family, "paper_benchmark": name, "role": role,
                   "variant": variant_label(*_variants(chosen)[role]),
                   "paper_success_pct": PAPER["table3"][family][role]}
            hit = ours[(ours["suite"] == family) & (ours["role"] == role)] if len(ours) else ours
            if hit.empty:
                row["status"] = "not run"
            else:
                r = hit.iloc[0]
                row |= {"status": "ours", "seeds": int(r["n_seeds"]), "episodes": int(r["episodes"]),
                        "success_pct": 100 * r["rate"], "ci_low_pct": 100 * r["ci_low"],
                        "ci_high_pct": 100 * r["ci_high"]}
            rows.append(row)
    return pd.DataFrame(rows)


def family_differences_frame(table: pd.DataFrame, chosen: dict, options: Options = Options()) -> pd.DataFrame:
    """Finding 5's three comparisons (I - A, H - A, H - I), paired by seed and task, on each family with runs
    alone. The verdict pools the families, so one family off the floor can be hidden among those at it; this
    shows each. `reading` is what the interval says for that family (findings.Claim.outcome), not a verdict."""
    roles = {role: {"paradigm": p, "plans": plans} for role, (p, plans) in _variants(chosen).items()}
    pairs = [(f"{chosen['I'][0]} - A", ">0", "I", "A"), ("H - A", ">0", "H", "A"),
             (f"H - {chosen['I'][0]}", "~0", "H", "I")]
    rows = []
    for family in FAMILIES:
        if select(table, suite=family, **MAIN).empty:
            continue
        for label, expected, x, y in pairs:
            claim = compare(table, label, expected, {"suite": family, **roles[x]}, {"suite": family, **roles[y]},
                            options)
            diff = claim.diff
            rows.append({"family": family, "comparison": label, "expected": expected,
                         "diff_pct": 100 * diff.mean if diff else np.nan,
                         "ci_low_pct": 100 * diff.low if diff else np.nan,
                         "ci_high_pct": 100 * diff.high if diff else np.nan,
                         "seeds": diff.seeds if diff else 0, "reading": claim.outcome(options.margin)})
    return pd.DataFrame(rows, columns=["family", "comparison", "expected", "diff_pct", "ci_low_pct", "ci_high_pct",
                                       "seeds", "reading"])


def generalization_frame(table: pd.DataFrame, chosen: dict, suite: str = "long") -> pd.DataFrame:
    """Success per evaluation-perturbation set ("none", each factor, "all") and role, trained unperturbed; the
    paper's COLOSSEUM all-perturbation success (another benchmark than ours) beside our "all" rows."""
    frame = _summary(select(table, suite=suite, **main_but("eval_perturbations")), chosen, ["eval_perturbations"])
    if frame.empty:
        raise ValueError(f"no runs on {suite!r} for the chosen variants {chosen}; run the notebook's specs first")
    order = ["none"] + sorted(set(frame["eval_perturbations"]) - {"none", "all"}) + ["all"]
    frame["order"] = frame["eval_perturbations"].map({k: i for i, k in enumerate(order)})
    frame = frame.sort_values(["order", "role"]).drop(columns="order").reset_index(drop=True)
    return frame.assign(paper_colosseum_all_pct=[PAPER["table3"]["generalization"][r] if p == "all" else np.nan
                                                 for p, r in zip(frame["eval_perturbations"], frame["role"])])


def generalization_figure(frame: pd.DataFrame) -> plt.Figure:
    """One bar group per perturbation set (none, each factor, all), one bar per role, 95% whiskers."""
    sets = list(dict.fromkeys(frame["eval_perturbations"]))
    roles = [r for r in ROLES if r in set(frame["role"])]
    fig, ax = plt.subplots(figsize=(max(6.4, 1.1 * len(sets) + 2), 3.8))
    width = 0.8 / len(roles)
    for k, role in enumerate(roles):
        rows = frame[frame["role"] == role].set_index("eval_perturbations").reindex(sets)
        x = np.arange(len(sets)) - 0.4 + width * (k + 0.5)
        variant = rows["variant"].dropna().iloc[0]
        ax.bar(x, 100 * rows["rate"], width, color=COLORS.get(variant.split()[0]), label=f"{role}: {variant}")
        whiskers(ax, x, rows, fmt="none", ecolor="black", lw=0.8)
    ax.set_xticks(np.arange(len(sets)), [s.replace("_", "\n") for s in sets], fontsize=8)
    ax.set_ylabel("success rate (%)")
    ax.set_ylim(0, 105)
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("Trained without perturbation, evaluated under each factor and all at once "
                 "(paper, COLOSSEUM all: A 6.1, I 6.2, H 7.4)", fontsize=9)
    fig.tight_layout()
    return fig


def pretraining_frame(table: pd.DataFrame, chosen: dict, suite: str = "long") -> pd.DataFrame:
    """Success of I and H trained from scratch and after planning pretraining, with the paper's pretrained
    success (Table 3's last row: its gains are +5.8 for I, +5.6 for H)."""
    frame = _summary(select(table, suite=suite, **main_but("planning_pretrain")), chosen, ["planning_pretrain"])
    frame = frame[frame["role"] != "A"].reset_index(drop=True)
    return frame.assign(paper_success_pct=[PAPER["table3"]["planning_pretrain"][r] if p else np.nan
                                           for p, r in zip(frame["planning_pretrain"], frame["role"])])


PLANNING_LOSSES = {"train_lang": "language", "train_visual": "visual", "train_foresight": "foresight",
                   "train_action": "action"}


def pretraining_losses_frame(table: pd.DataFrame, chosen: dict, suite: str = "long") -> pd.DataFrame:
    """The final training losses (mean of the last log window) of the runs pretraining_frame compares, mean and
    spread over seeds per role x planning_pretrain. Not the paper's metric: it says whether stage 1 left the
    planning heads ahead after an equal stage-2 budget, which success cannot tell while every rate is 0. A plan
    type the variant lacks reads NaN."""
    rows = select(table, suite=suite, **main_but("planning_pretrain")).drop_duplicates("config_hash")
    parts = []
    for role in ("I", "H"):
        mine = select(rows, paradigm=chosen[role][0], plans=chosen[role][1])
        for pretrained, group in mine.groupby("planning_pretrain", sort=True):
            row = {"role": role, "variant": variant_label(*chosen[role]), "planning_pretrain": bool(pretrained),
                   "n_seeds": group["seed"].nunique()}
            for column, name in PLANNING_LOSSES.items():
                values = group[column] if column in group else pd.Series(dtype=float)
                row |= {f"{name}_loss": values.mean(), f"{name}_loss_std": values.std(ddof=1)}
            parts.append(row)
    return pd.DataFrame(parts, columns=["role", "variant", "planning_pretrain", "n_seeds",
                                        *[f"{n}_loss{s}" for n in PLANNING_LOSSES.values() for s in ("", "_std")]])
