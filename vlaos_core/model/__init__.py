"""The VLA-OS model family: VLM backbone, planning heads, action heads, paradigms, the DP baseline, the
reference policies.

May import: spec, data's file format and visual-plan format (demos.py, visual_plan.py). Not the simulator,
the dataset or the evaluator: a model reads its widths from its config, and evaluate/policy.py adapts the
environment's observations and actions to it.
"""
