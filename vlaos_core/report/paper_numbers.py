"""The paper's reported numbers that the notebooks draw beside ours (success rates in percent).

Transcribed from the paper's own tables (its LaTeX source). Every table and figure that shows one of these
labels it "paper"; none of them ever enters a results table or a finding's statistic.
"""

PAPER = {
    # Table 1 (tab:sanity-check), the from-scratch rows: "VLA-OS-A-S (scratch, ours)" and
    # "Diffusion Policy (scratch)"; LIBERO-Spatial / Object / Goal / Long, average of the top-3 checkpoints
    # over 20 rollouts, and the paper's "Average" column as printed (the text: A-S is +13.2 over DP).
    "table1": {
        "A": {"spatial": 87.0, "object": 96.5, "goal": 92.7, "long": 66.0, "average": 85.6},
        "DP": {"spatial": 78.3, "object": 92.5, "goal": 68.3, "long": 50.5, "average": 72.4},
    },
    # Table 2 (tab:planning-representation), LIBERO-Long success of each paradigm x planning set; the
    # paper's differences in parentheses are these minus VLA-OS-A's 66.0 on LIBERO-Long (Table 1).
    "table2": {
        "A": 66.0,
        "I-I": {"L": 68.0, "V": 71.0, "IF": 72.5, "L+V": 66.7, "L+IF": 73.3, "V+IF": 71.0, "L+V+IF": 71.7},
        "I-E": {"L": 60.5, "V": 52.5, "IF": 67.5, "L+V": 42.7, "L+IF": 56.7, "V+IF": 56.7, "L+V+IF": 50.7},
        "H": {"L": 63.5, "V": 69.0, "IF": 71.7, "L+V": 71.5, "L+IF": 72.0, "V+IF": 73.7, "L+V+IF": 74.2},
    },
}
