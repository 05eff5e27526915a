"""The VLA-OS model family: VLM backbone, planning heads, action heads, paradigms, the DP baseline.

May import: spec, sim (the action scale), data (the visual-plan format, the observation batch).
"""
