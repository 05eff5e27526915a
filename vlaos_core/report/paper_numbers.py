"""The paper's reported numbers that the notebooks draw beside ours (success rates in percent; Tables 4-6 give
scores in [0, 1]).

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
    # Table 3 (tab:performance-comparison): VLA-OS-A / -I / -H on each benchmark family, the generalization
    # row (COLOSSEUM, trained without perturbation, tested on all perturbations) and planning-head pretraining
    # (LIBERO-90 -> LIBERO-Long; A has none). The kit's family names: 3d = The COLOSSEUM, deformable = the
    # real-world deformable tasks, assembly = FurnitureBench, articulated = DexArt, dual_arm = PerAct2.
    "table3": {
        "long": {"A": 66.0, "I": 73.3, "H": 74.2},
        "3d": {"A": 34.4, "I": 35.7, "H": 35.3},
        "deformable": {"A": 28.5, "I": 35.4, "H": 33.6},
        "assembly": {"A": 11.0, "I": 14.0, "H": 14.0},
        "articulated": {"A": 45.0, "I": 49.0, "H": 48.0},
        "dual_arm": {"A": 21.0, "I": 28.0, "H": 29.0},
        "generalization": {"A": 6.1, "I": 6.2, "H": 7.4},
        "planning_pretrain": {"I": 79.1, "H": 79.8},
    },
    # Table 4 (tab:performance-high-low), LIBERO-Long: DCS and IFS per representation (I-I has no IFS).
    "table4": {
        "I-I": {"L": {"dcs": 0.79}, "V": {"dcs": 0.83}, "IF": {"dcs": 0.92}},
        "H": {"L": {"dcs": 0.81, "ifs": 0.84}, "V": {"dcs": 0.86, "ifs": 0.93}, "IF": {"dcs": 0.94, "ifs": 0.90}},
    },
    # Tables 5 and 6 (tab:continual_paradigm, tab:continual_representation): sequential fine-tuning over the
    # 10 LIBERO-Long tasks; I and H with L+V+IF (Table 5), and the representations on I (Table 6).
    "table5": {"A": {"fwt": 0.71, "nbt": 0.32, "auc": 0.25}, "I": {"fwt": 0.75, "nbt": 0.43, "auc": 0.29},
               "H": {"fwt": 0.80, "nbt": 0.45, "auc": 0.32}},
    "table6": {"L": {"fwt": 0.72, "nbt": 0.47, "auc": 0.26}, "V": {"fwt": 0.74, "nbt": 0.40, "auc": 0.28},
               "IF": {"fwt": 0.75, "nbt": 0.39, "auc": 0.27}},
}
