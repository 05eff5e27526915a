"""Data: demo files (HDF5, LIBERO layout), collection with the scripted experts, planning annotations, the
visual-plan format and the training dataset.

    demos.py        the file layout, its reader (also for real LIBERO files) and writer
    collect.py      the experts run into demo files (`python -m vlaos_core collect`)
    annotate.py     language / visual / foresight annotations from privileged sim state (`annotate`)
    visual_plan.py  `<loc_i>` tokens: format, parse, draw (shared with the model)
    dataset.py      DemoDataset: frames, normalised actions, plan targets, augmentation
    replay.py       experience replay: earlier tasks' samples joined to each batch (continual learning)

May import: spec, sim.
"""
