"""Experiments: profiles (how big a run is), the results store, the runner and what reads a run back.

    profiles.py      smoke / quick / full: seeds, episodes, budgets, the grids of the paper's tables
    results.py       ResultRecord, the results store (one JSON record per finished run), run_experiment
    runner.py        one RunSpec -> one ResultRecord: demos, model, training, evaluation, latency
    run_folder.py    a trained run's folder read back: model, tokenizer, stats, configs, Policy, dataset
    evaluate_run.py  `python -m vlaos_core eval`: a run folder's success rates and videos
    bottleneck.py    DCS / IFS of a trained run (Table 4) and their hook into its record
    continual.py     sequential fine-tuning over a suite's tasks (Tables 5-6), with or without replay

May import: spec, sim, data, model, train, evaluate.
"""
