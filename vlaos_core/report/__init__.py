"""Reporting: from records to the paper's tables, figures and findings.

    stats.py          paired differences over seeds, intervals and the verdict guards
    findings.py       the paper's findings as claims over records, each with a verdict and its statistic
    plots.py          Tables 1-2 and their figures
    paradigms.py      Table 3: the paradigms across families, under perturbation, after planning pretraining
    scalability.py    Fig. 6: success against the share of the data and against model size
    continual.py      Tables 5-6: FWT / NBT / AUC and the success matrices behind them
    viz.py            contact sheets, annotation overlays, rollout strips: the benchmark's figures
    benchmark_figures.py  the command that writes them (`python -m vlaos_core figures`)
    look_inside.py    a trained run's batch, plans, foresight and chunk timing, drawn for the notebooks
    paper_numbers.py  the paper's own numbers, labelled as such wherever they appear
    notebook.py       what a notebook cell calls
    reproduce.py      the main job: run the notebooks top to bottom (`python -m vlaos_core reproduce`)

May import every stage before it.
"""
