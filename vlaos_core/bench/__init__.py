"""Benchmarks that print numbers: `python -m vlaos_core bench sim | model | learn`.

    sim.py    expert success and simulator throughput
    model.py  parameter counts, training and inference speed per paradigm
    learn.py  closed-loop success against training CPU-minutes: the command line; its settings in
              learn_config.py, the curves' training, evaluation and report in curves.py

May import any stage; no stage imports bench.
"""
