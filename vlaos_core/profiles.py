"""Run profiles are data: how many seeds, episodes, demos and steps, and which part of the paper's grid.

    profile = get_profile("quick")
    specs = profile.representation_grid()        # Table 2: A, and I-I / I-E / H x the profile's plan sets
    specs = profile.sanity_grid()                # Table 1: A and the DP baseline on the four suites

- smoke: CI. Every notebook end to end in about two minutes: one seed, a few steps, two tasks per suite,
  short episodes. Checks that the pipeline runs; its numbers mean nothing.
- quick: a laptop CPU, every notebook in at most 30 minutes. Two seeds, ten episodes per task; Table 2
  runs the documented subset L, V, IF and L+V+IF for each planning paradigm.
- full: the paper's grid (all seven planning sets, four data fractions, four model sizes), three seeds and
  50 episodes per task, enough to separate a few points of success rate; a GPU or a long CPU run.

`run_extra` is merged into every spec's `extra` (so into its config hash); `vlaos_core/experiment.py`'s
docstring lists the keys it reads (tasks_per_suite, eval_max_steps, image_size, image_tokenizer_steps, ...).

Calibration (2-core CPU, 2026-12-12). VLA-OS-A-S trains at about 100 samples/s on one core; on one task
with 50 demos it needed about 1,500 steps of batch 32 (7 CPU-minutes) to reach 15/100 closed-loop successes.
A notebook's 30 minutes cannot buy that for every variant of a grid, so `quick` spends them on the whole
pipeline at real data sizes, two paired seeds and the cost measurements (training cost, inference latency,
planning share, which Findings 3 and 10 rest on); its success rates are expected to sit near zero and the
success-based verdicts to come out inconclusive. `full` is the profile whose success rates mean something.
Measured with 3 tasks per suite, 10 episodes and 150 steps: notebook 00 took 13 minutes, notebook 01 was on
course for 48 (the language head trains at 0.6 s a step against A's 0.13, and I-E / H generate a language
plan in about 280 ms per chunk), hence 2 tasks, 8 episodes and 100 steps.

Power: seeds against episodes. The seed is the unit of replication (stats.py), so the number of seeds sets
what a success verdict can detect. The smallest true difference in success (in steps of 0.05) that a claim
"a - b > 0" calls reproduced in 80% of simulated tables (tests/test_calibration.py's model and the findings'
verdict rule, 2,000 tables per point, base rate 0.5, an independent seed effect of sd 0.05 / 0.10 per run):

    tasks x episodes per task    2 x 8       2 x 20      2 x 50      10 x 8      10 x 20     10 x 50
    seed sd                      .05  .10    .05  .10    .05  .10    .05  .10    .05  .10    .05  .10
    2 seeds                      beyond 0.80 everywhere: the t quantile with one degree of freedom is 12.7
    3 seeds                      0.55 0.70   0.40 0.55   0.35 0.50   0.35 0.55   0.30 0.50   0.30 0.50
    5 seeds                      0.30 0.40   0.25 0.30   0.20 0.30   0.20 0.30   0.15 0.30   0.15 0.25
    8 seeds                      0.25 0.30   0.15 0.25   0.15 0.20   0.15 0.20   0.10 0.20   0.10 0.20

Seeds buy more than episodes: at seed sd 0.10, full's 3 seeds x 10 tasks x 50 episodes (1,500 episodes a
variant) detect 50 points, 8 seeds x 2 tasks x 8 episodes (128) detect 30. Two seeds can never decide a
success claim, hence quick's three seeds; at 2 tasks x 8 episodes they detect differences of 55-70 points
only, so quick's success verdicts say "inconclusive" unless the variants differ by that much.
"""
from dataclasses import dataclass, field

from vlaos_core.results import RunSpec, parse_plans

TABLE1_SUITES = ("spatial", "object", "goal", "long")
PLANNING_PARADIGMS = ("I-I", "I-E", "H")
ALL_PLAN_SETS = ("L", "V", "IF", "L+V", "L+IF", "V+IF", "L+V+IF")


class UnknownProfileError(ValueError):
    """No profile of that name."""


@dataclass(frozen=True)
class Profile:
    name: str
    description: str
    seeds: tuple[int, ...]
    episodes_per_task: int
    demos_per_task: int
    train_steps: int
    batch_size: int
    size: str
    plan_sets: tuple[str, ...]            # Table 2 columns this profile runs
    data_fractions: tuple[float, ...]     # data-scalability figure
    model_sizes: tuple[str, ...]          # model-scalability figure
    suites: tuple[str, ...] = TABLE1_SUITES
    paradigms: tuple[str, ...] = PLANNING_PARADIGMS
    n_envs: int = 8                       # environments evaluated in lockstep
    notebook_minutes: float = 30.0        # target wall time of one notebook on the reference machine
    run_extra: dict = field(default_factory=dict)
    vlm_pretrain: dict | None = None      # {"demos_per_task", "steps"}: every VLM starts caption-pretrained

    def __post_init__(self):
        if not self.seeds or len(set(self.seeds)) != len(self.seeds):
            raise ValueError(f"profile {self.name}: seeds must be distinct and non-empty, got {self.seeds}")
        for plans in self.plan_sets:
            parse_plans(plans)
        if not all(0 < f <= 1 for f in self.data_fractions):
            raise ValueError(f"profile {self.name}: data_fractions must lie in (0, 1], got {self.data_fractions}")

    def spec(self, suite: str, paradigm: str, plans=(), seed: int | None = None, **overrides) -> RunSpec:
        """A RunSpec with this profile's budget; `overrides` set any other RunSpec field."""
        extra = {**self.run_extra, **overrides.pop("extra", {})}
        budget = dict(size=self.size, train_steps=self.train_steps, batch_size=self.batch_size,
                      demos_per_task=self.demos_per_task, episodes_per_task=self.episodes_per_task)
        budget.update(overrides)
        return RunSpec(suite=suite, paradigm=paradigm, plans=parse_plans(plans),
                       seed=self.seeds[0] if seed is None else seed, extra=extra, **budget)

    def specs(self, suite: str, variants, **overrides) -> list[RunSpec]:
        """Every (paradigm, plans) variant x every seed, seed-major so a partial run has all variants paired."""
        return [self.spec(suite, paradigm, plans, seed, **overrides)
                for seed in self.seeds for paradigm, plans in variants]

    def sanity_grid(self) -> list[RunSpec]:
        """Table 1: VLA-OS-A and the from-scratch DP baseline on each suite."""
        return [spec for suite in self.suites for spec in self.specs(suite, [("A", ()), ("DP", ())])]

    def representation_grid(self, suite: str = "long") -> list[RunSpec]:
        """Table 2: A (the baseline every cell is compared to) and each planning paradigm x plan set."""
        variants = [("A", ())] + [(p, plans) for p in self.paradigms for plans in self.plan_sets]
        return self.specs(suite, variants)

    def to_dict(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in self.__dict__.items()}


PROFILES = {
    "smoke": Profile(
        name="smoke", description="CI: every notebook end to end in about two minutes; numbers mean nothing",
        seeds=(0,), episodes_per_task=1, demos_per_task=2, train_steps=2, batch_size=4, size="S",
        plan_sets=("L+V+IF",), data_fractions=(0.5, 1.0), model_sizes=("S",), n_envs=2,
        notebook_minutes=2.0, run_extra={"tasks_per_suite": 2, "eval_max_steps": 20, "image_size": 32,
                                           "image_tokenizer_steps": 20}),
    "quick": Profile(
        name="quick", description="laptop CPU: every notebook in at most 30 minutes",
        seeds=(0, 1, 2), episodes_per_task=8, demos_per_task=10, train_steps=100, batch_size=16, size="S",
        plan_sets=("L", "V", "IF", "L+V+IF"), data_fractions=(0.1, 0.4, 1.0), model_sizes=("S", "B"),
        notebook_minutes=30.0, run_extra={"tasks_per_suite": 2, "eval_max_steps": None, "image_size": 64,
                                            "image_tokenizer_steps": 100}),
    "full": Profile(
        name="full", description="the paper's grid, 3 seeds, 50 episodes per task; a GPU or a long CPU run",
        seeds=(0, 1, 2), episodes_per_task=50, demos_per_task=50, train_steps=20_000, batch_size=64, size="S",
        plan_sets=ALL_PLAN_SETS, data_fractions=(0.1, 0.4, 0.7, 1.0), model_sizes=("S", "B", "M", "L"),
        notebook_minutes=24 * 60.0,
        run_extra={"tasks_per_suite": None, "eval_max_steps": None, "image_size": 64}),
}


def get_profile(name: str) -> Profile:
    if name not in PROFILES:
        raise UnknownProfileError(f"unknown profile {name!r}; expected one of {sorted(PROFILES)}")
    return PROFILES[name]
