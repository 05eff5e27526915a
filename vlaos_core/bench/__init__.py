"""Benchmarks that print numbers: `python -m vlaos_core bench sim | model | learn`.

    sim.py    expert success and simulator throughput
    model.py  parameter counts, training and inference speed per paradigm
    learn.py  closed-loop success against training CPU-minutes

May import any stage; no stage imports bench.
"""
