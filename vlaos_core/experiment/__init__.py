"""Experiments: profiles (how big a run is), the results store and the runner.

    profiles.py  smoke / quick / full: seeds, episodes, budgets, the grids of the paper's tables
    results.py   ResultRecord, the results store (one JSON record per finished run), run_experiment
    runner.py    one RunSpec -> one ResultRecord: demos, model, training, evaluation, latency
    evaluate_run.py  `python -m vlaos_core eval`: a run folder -> a Policy, success rates, videos

May import: spec, sim, data, model, train, evaluate.
"""
