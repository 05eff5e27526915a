"""vlaos-kit core: a small-scale, CPU-friendly reproduction of VLA-OS.

Data flows one way, one subpackage per stage; a package imports only the ones before it:

    spec        the vocabulary: paradigms, plans, sizes, suites, RunSpec, ConfigError
    sim         the MuJoCo benchmark: scenes, tasks and suites, perturbations, environment, scripted experts
    data        demo files, collection, planning annotations, the visual-plan format, the dataset
    model       the VLA-OS family: backbone, planning and action heads, paradigms, the DP baseline
    train       the trainer, the model/dataset factory, VLM caption pretraining, the `train` command
    evaluate    closed-loop rollouts and their metrics
    experiment  profiles, the results store, the runner that turns a RunSpec into a record
    report      verdict statistics, findings, plots and figures, the paper's numbers, notebooks, `reproduce`
    bench       the sim, model and learning benchmarks (may import any stage)

atomic.py (atomic writes), config.py (the config dataclasses' rule checks, to_dict and from_dict), paths.py
(CLI path checks) and diff.py (settings diffs) are utilities every stage may import. tests/test_layout.py
checks the order and that there is no import cycle.
"""

__version__ = "0.1.0"
