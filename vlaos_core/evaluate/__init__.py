"""Evaluation: closed-loop rollouts of a policy in lockstep environments, per-task success.

    rollouts.py    `evaluate(policy, tasks, ...)` and the episodes table
    metrics.py     a success rate's interval
    continual.py   FWT / NBT / AUC of a sequential fine-tuning run's success matrix
    bottleneck.py  the bottleneck study's subtask starts with their labels, and when a plan is correct
    policy.py      `Policy`: a trained model behind that protocol, the adapter between environment and model

May import: spec, sim, data, model (a policy is anything with reset / act over observation batches; only
policy.py knows the models).
"""
