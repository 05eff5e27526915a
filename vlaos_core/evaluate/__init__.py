"""Evaluation: closed-loop rollouts of a policy in lockstep environments, per-task success.

    rollouts.py  `evaluate(policy, tasks, ...)` and the episodes table

May import: spec, sim (a policy is anything with reset / act over observation batches).
"""
