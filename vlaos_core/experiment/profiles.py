"""Run profiles are data: how many seeds, episodes, demos and steps, and which part of the paper's grid.

    profile = get_profile("quick")
    specs = profile.representation_grid()        # Table 2: A, and I-I / I-E / H x the profile's plan sets
    specs = profile.sanity_grid()                # Table 1: A and the DP baseline on the four suites

- smoke: CI. Every notebook end to end in about two minutes: one seed, a few steps, two tasks per suite,
  short episodes. Checks that the pipeline runs; its numbers mean nothing.
- quick: a laptop CPU. Three seeds, two tasks per suite, 16 episodes per task, 700 steps of batch 64 with
  the learning recipe below (the knee of A-S's curve); notebook 00 in about 2 hours on 2 cores with --jobs 2.
- full: the paper's grid (all seven planning sets, four data fractions, four model sizes), three seeds and
  50 episodes per task, enough to separate a few points of success rate; a GPU or a long CPU run.

On a 3D suite (`3d`) every VLA (not DP, which is RGB only) also reads a point cloud of `point_cloud` points
per observation, as the paper's models do on COLOSSEUM: smoke 32, quick 128, full 512 (a 512-point cloud of
both 64 px cameras costs about 12 CPU-ms, 128 points about 9; measured 2026-12-18).

`run_extra` is merged into every spec's `extra` (so into its config hash): a dict of `spec.RunSettings` fields
(image_tokenizer_steps, model, train, data, policy, demo_noise, ...).

The learning recipe (RECIPE, in every profile's run_extra) comes from `python -m vlaos_core bench learn`
(figures/learning/README.md has every command and curve), A-S on the first two `goal` tasks, 50 demos each,
50 closed-loop episodes a point:
- absolute end-effector targets (turned into deltas at run time), random shift (4 px), batch 64 at lr 1e-3
  cosine to 1e-4, EMA 0.999 warmed up (figures/learning/masked-pads/: delta actions end at 1 of 40);
- the chunk steps past a demo's end learned as its last action (`mask_padding` False), not masked out of the
  loss. A demo ends the step its object is let go, so masked they leave one "open the gripper" label per demo:
  A-S then carries the cube into the bowl and never lets go, and its curve falls while its loss falls. Over
  20 CPU-minutes, 6 points: masked 9, 4, 4, 1, 2, 4 of 50, learned 24, 21, 26, 30, 31, 28; the pixel
  reference masked 5 -> 2, learned 35-43; the blind reference 1 against 19 (figures/learning/collapse/);
- the VLM's keypoint token (VLMConfig.keypoints 32, one spatial-softmax token per image): 12, 27, 32, 33 of 50
  over 8 CPU-minutes against 22, 18, 23, 24 without; no dropout in the heads (20 of 50 at the end) and batch 32
  (30 of 50) were no better (figures/learning/levers/).

Calibration of quick (2-core CPU, 2026-12-24): steps from the knee of A-S's curve, where it first reaches 90% of
its plateau (bench.curves.knee). On goal over 3 seeds, 12 CPU-minutes each, pooled success 31, 53, 57, 63, 59,
58% at about 230, 480, 720, 960, 1,200, 1,440 steps: plateau 61%, knee at the third point, about 720 steps
(figures/learning/parity/goal/). So quick trains 700 steps: A-S costs about 0.5 CPU-s a step of batch 64 with
the keypoint token, DP about 0.3, the references 3 ms, and notebook 00's 48 runs (A, DP, blind and oracle x
4 suites x 3 seeds) take under 2 hours with `--jobs 2` on 2 cores. Every planning variant trains the same 700
steps (a language head about doubles A's step: notebook 01's 13 variants x 3 seeds are a night).
Table 1's Diffusion Policy trains to its own knee, not A-S's (`baseline_steps`): on the same goal curves DP
(3 seeds, 12 CPU-minutes, about 2,150 steps) pools 3, 31, 35, 49, 49, 57% and first reaches 90% of its plateau
at about 1,430 steps (figures/learning/action-head/): at A-S's 700 steps it is still climbing (about 30%), and
1,400 of its 0.3 CPU-s steps cost about 1.2 times A-S's 700 of 0.5 s: each model is compared at its knee,
at nearly equal training CPU.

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
from dataclasses import dataclass, field, replace

from vlaos_core.config import Config
from vlaos_core.spec import (
    ALL_PLAN_SETS,
    PLANNING_PARADIGMS,
    REFERENCES,
    SIZES,
    TABLE1_SUITES,
    WITHOUT_VLM,
    ConfigError,
    RunSpec,
    parse_plans,
)

# Training choices shared by every profile (measured by bench learn, see the module docstring).
RECIPE = {"data": {"action_key": "abs_actions", "shift": 4, "mask_padding": False},
          "train": {"lr": 1e-3, "min_lr": 1e-4, "ema": 0.999},
          "model": {"vlm": {"keypoints": 32}}}


class UnknownProfileError(ConfigError):
    """No profile of that name."""


POINT_CLOUD_SUITES = ("3d",)   # suites whose models also read point clouds, as the paper's do on COLOSSEUM


@dataclass(frozen=True)
class Profile(Config):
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
    image_size: int = 64                  # camera resolution of every run
    tasks_per_suite: int | None = None    # each suite's first N tasks (None: all)
    eval_max_steps: int | None = None     # cap on an evaluation episode (None: the task's own budget)
    n_envs: int = 8                       # environments evaluated in lockstep
    notebook_minutes: float = 30.0        # target wall time of one notebook on the reference machine
    run_extra: dict = field(default_factory=dict)
    vlm_pretrain: dict | None = None      # {"demos_per_task", "steps"}: every VLM starts caption-pretrained
    threads: int | None = None            # torch CPU threads while its runs train and evaluate (None: torch's)
    planning_pretrain: dict = field(default_factory=dict)   # notebook 02: stage 1's settings (runner.PLANNING_PRETRAIN)
    continual_suite: str = "long"         # notebook 05: the suite (the paper's is LIBERO-Long) whose ...
    continual_tasks: int = 10             # ... first N tasks are learned one after another, ...
    continual_points: int = 11            # ... each evaluated at N points along its training (e = 0 included)
    point_cloud: int = 128                # points each observation's cloud has for a model on a 3D suite
    reference_steps: int = 10_000         # the blind and oracle references' steps (about 35 CPU-s at batch 64)
    baseline_steps: int | None = None     # Table 1's Diffusion Policy: its own knee (None: train_steps)

    def __post_init__(self):
        super().__post_init__()
        if not self.seeds or len(set(self.seeds)) != len(self.seeds):
            raise ValueError(f"profile {self.name}: seeds must be distinct and non-empty, got {self.seeds}")
        for plans in self.plan_sets:
            parse_plans(plans)
        unknown = [s for s in self.model_sizes if s not in SIZES]
        if unknown:
            raise ValueError(f"profile {self.name}: model_sizes {unknown} are not sizes; expected some of {SIZES}")
        if not all(0 < f <= 1 for f in self.data_fractions):
            raise ValueError(f"profile {self.name}: data_fractions must lie in (0, 1], got {self.data_fractions}")

    def spec(self, suite: str, paradigm: str, plans=(), seed: int | None = None, **overrides) -> RunSpec:
        """A RunSpec with this profile's budget; `overrides` set any other RunSpec field."""
        extra = {**self.run_extra, **overrides.pop("extra", {})}
        budget = dict(size=self.size, train_steps=self.train_steps, batch_size=self.batch_size,
                      demos_per_task=self.demos_per_task, episodes_per_task=self.episodes_per_task,
                      image_size=self.image_size, tasks_per_suite=self.tasks_per_suite,
                      eval_max_steps=self.eval_max_steps)
        budget.update(overrides)
        if suite in POINT_CLOUD_SUITES and paradigm not in WITHOUT_VLM:   # the paper's 3D action head (VLAs only)
            extra = {**extra, "model": {"point_cloud": self.point_cloud, **extra.get("model", {})}}
        return RunSpec(suite=suite, paradigm=paradigm, plans=parse_plans(plans),
                       seed=self.seeds[0] if seed is None else seed, extra=extra, **budget)

    def specs(self, suite: str, variants, **overrides) -> list[RunSpec]:
        """Every (paradigm, plans) variant x every seed, seed-major so a partial run has all variants paired."""
        return [self.spec(suite, paradigm, plans, seed, **overrides)
                for seed in self.seeds for paradigm, plans in variants]

    def sanity_grid(self) -> list[RunSpec]:
        """Table 1: VLA-OS-A and the from-scratch DP baseline on each suite, and beside them the blind and
        state-oracle references (model/reference.py; seconds to train): what a rate is without perception, or
        with perfect perception."""
        dp_steps = self.baseline_steps or self.train_steps

        def paired(suite):   # seed-major, as specs(): a partial run has A and DP of each seed
            return [s for seed in self.seeds for s in (self.spec(suite, "A", (), seed),
                                                       self.spec(suite, "DP", (), seed, train_steps=dp_steps))]

        return [spec for suite in self.suites for spec in paired(suite) + self.reference_specs(suite)]

    def instruction_swaps(self, specs) -> list[RunSpec]:
        """Each learned model's spec (not the references') evaluated once more with every episode told the next
        task's instruction (extra.swap_instructions): evaluations of the same trained models."""
        return [replace(s, extra=replace(s.extra, swap_instructions=True))
                for s in specs if s.paradigm not in REFERENCES]

    def reference_specs(self, suite: str, references=("blind", "oracle")) -> list[RunSpec]:
        """The blind and oracle references (model/reference.py) on `suite`, every seed, at reference_steps: they
        learn from a few numbers per step, so their level costs seconds (the oracle on `long` needs about
        10,000 steps: 2 of 50 episodes at 3,000, 14 of 50 at 10,000)."""
        return self.specs(suite, [(r, ()) for r in references], train_steps=self.reference_steps)

    def representation_grid(self, suite: str = "long") -> list[RunSpec]:
        """Table 2: A (the baseline every cell is compared to) and each planning paradigm x plan set, and the
        blind and oracle references beside them."""
        variants = [("A", ())] + [(p, plans) for p in self.paradigms for plans in self.plan_sets]
        return self.specs(suite, variants) + self.reference_specs(suite)

    def data_grid(self, variants, suite: str = "long") -> list[RunSpec]:
        """Fig. 6a: each variant trained on each of the profile's shares of every task's demonstrations."""
        return [spec for fraction in self.data_fractions
                for spec in self.specs(suite, variants, data_fraction=fraction)]

    def size_grid(self, variants, suite: str = "pretrain") -> list[RunSpec]:
        """Fig. 6b: each variant at each of the profile's model sizes, with the same steps and batch."""
        return [spec for size in self.model_sizes for spec in self.specs(suite, variants, size=size)]

    def continual_specs(self, variants, replay: int = 0, suite: str | None = None) -> list[RunSpec]:
        """Tables 5-6: each variant learns the first `continual_tasks` tasks of `suite` (the profile's
        `continual_suite`) in sequence (train_steps per task), with `replay` samples per earlier task replayed
        (0: Sequential, the paper's protocol)."""
        settings = {"points": self.continual_points, **({"replay": replay} if replay else {})}
        return self.specs(suite or self.continual_suite, variants, protocol="continual",
                          tasks_per_suite=self.continual_tasks, extra={"continual": settings})


PROFILES = {
    "smoke": Profile(
        name="smoke", description="CI: every notebook end to end in about two minutes; numbers mean nothing",
        seeds=(0,), episodes_per_task=1, demos_per_task=2, train_steps=2, batch_size=4, size="S",
        plan_sets=("L+V+IF",), data_fractions=(0.5, 1.0), model_sizes=("S",), n_envs=2,
        notebook_minutes=2.0, image_size=32, tasks_per_suite=2, eval_max_steps=20, continual_tasks=2,
        continual_points=2, planning_pretrain={"demos_per_task": 1}, point_cloud=32, reference_steps=4,
        run_extra={"image_tokenizer_steps": 20, **RECIPE}),
    "quick": Profile(
        name="quick", description="laptop CPU: notebook 00 in about 2 hours on 2 cores with --jobs 2",
        seeds=(0, 1, 2), episodes_per_task=16, demos_per_task=50, train_steps=700, batch_size=64, size="S",
        plan_sets=("L", "V", "IF", "L+V+IF"), data_fractions=(0.1, 0.4, 1.0), model_sizes=("S", "B"),
        notebook_minutes=120.0, tasks_per_suite=2, continual_tasks=4, continual_points=3, baseline_steps=1400,
        # every quick model scores 0 on `long` (notebooks 01, 02), which would make every FWT and NBT 0;
        # `articulated` is the one family notebook 02 measured off the floor at this budget
        continual_suite="articulated",
        run_extra={"image_tokenizer_steps": 100, **RECIPE}),
    "full": Profile(
        name="full", description="the paper's grid, 3 seeds, 50 episodes per task; a GPU or a long CPU run",
        seeds=(0, 1, 2), episodes_per_task=50, demos_per_task=50, train_steps=20_000, batch_size=64, size="S",
        plan_sets=ALL_PLAN_SETS, data_fractions=(0.1, 0.4, 0.7, 1.0), model_sizes=("S", "B", "M", "L"),
        notebook_minutes=24 * 60.0, planning_pretrain={"demos_per_task": 50}, point_cloud=512,
        run_extra=RECIPE),
}


def get_profile(name: str) -> Profile:
    if name not in PROFILES:
        raise UnknownProfileError(f"unknown profile {name!r}; expected one of {sorted(PROFILES)}")
    return PROFILES[name]
