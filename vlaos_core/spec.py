"""The kit's vocabulary, defined once: paradigms, planning representations, sizes, suites, action losses,
and the RunSpec every experiment is made of, with its typed settings (RunSettings). The one configuration
error, ConfigError, lives in config.py with the config mechanism and is importable from here.

    spec = RunSpec(suite="long", paradigm="I-E", plans=("L", "V"), seed=1, train_steps=300)
    parse_plans("V+L")      # ("L", "V"): one grammar, "+"-joined in canonical order; "none" is the empty set

The planning representations (`REPRESENTATIONS`) and the paradigms (`PARADIGM_PARTS`) are registries of
declared facts: whether a plan is an image or tokens, whether its tokens are spatial, what a paradigm is made of
(a VLM, planning heads, an action head that reads the plans, a separate low level). The model, the runner, the
studies and the reports read those facts, never a name, so a new entry is one line here plus what is new about
it. Every other module imports these names from here and defines none of its own. A command line that takes
commas ("L,V,IF") converts them at the edge (`plans_from_cli`).

Spec fields the findings read (see report/findings.py): `planning_pretrain` (the planning heads were pretrained
on the `pretrain` suite first, Table 3's last row), `eval_perturbations` ("none", or the label of the
perturbations applied at evaluation only, e.g. "all" for the generalization row), `protocol` ("multitask",
or "continual" for sequential fine-tuning, whose record carries run-level metrics fwt / nbt / auc). Paradigm
"DP" is the from-scratch Diffusion-Policy-style baseline of Table 1; "blind", "oracle" and "pixel" are the reference
policies (no image; privileged object state; a plain conv pixel policy) read beside every learned rate. A spec's
config hash is the sha256 of its
canonical JSON and SCHEMA_VERSION, so dict order never matters.
"""
import dataclasses
import hashlib
import json
from dataclasses import dataclass

from vlaos_core.config import (
    Config,
    ConfigError,
    Rule,
    boolean,
    integer,
    mapping,
    number,
    one_of,
    optional,
    positive,
    setting,
    text,
)

SCHEMA_VERSION = 3                 # 2: RunSpec.pretrained_vlm; 3: typed image_size, tasks_per_suite, eval_max_steps,
                                   # perturbations


@dataclass(frozen=True)
class Representation:
    """A planning representation, declared once: every stage reads these facts instead of testing its name."""
    key: str                 # its name in a planning set's label: "L" in "L+V+IF"
    name: str                # forward()'s loss key; a token plan's batch keys are f"{name}_ids", f"{name}_mask"
    paper_name: str
    annotation: str          # the demos' annotation it learns from (data/<demo>/annotations/<annotation>); a
                             # token plan's is also the field of evaluate.bottleneck.SubtaskReference it is scored on
    image: bool = False      # a goal image from the foresight head; False: a token sequence from TokenPlanHead
    spatial: bool = False    # its tokens hold <loc_i> bins: shifted with the image, decoded and drawn on the frame
    max_len: str = ""        # the VLAConfig field of a token plan's generation budget

    @property
    def kind(self) -> str:
        """How a consumer shows or reads it: "image", "drawn" (spatial tokens, drawn on the frame) or "text"."""
        return "image" if self.image else "drawn" if self.spatial else "text"


@dataclass(frozen=True)
class Paradigm:
    """A paradigm as a composition of parts (robomimic's HBC is a planner plus an actor): what it is made of
    and how its plans reach its actions. The model, the runner and the studies read these facts."""
    key: str
    paper_name: str
    vlm: bool = True             # a VLM trunk (False: the DP baseline and the reference policies)
    planning: bool = False       # planning heads: a non-empty planning set
    explicit: bool = False       # the action head reads the plans, generated first at inference (I-E)
    hierarchical: bool = False   # a separate low-level policy fed the plans (H), trained on ground-truth plans
    starts_from: str = ""        # a paradigm whose trained model (same plans, size, seed, budget) this one's
                                 # trunk starts from: a run the runner schedules first
    reference: bool = False      # an instrument read beside every learned rate (model/reference.py)

    @property
    def acts_on_plans(self) -> bool:
        """Its actions follow the plans it generates (I-E, H): what IFS scores."""
        return self.explicit or self.hierarchical


REPRESENTATIONS = {r.key: r for r in (
    Representation("L", "lang", "language plan", "language", max_len="lang_max_len"),
    Representation("V", "visual", "visual plan", "visual", spatial=True, max_len="visual_max_len"),
    Representation("IF", "foresight", "image foresight", "foresight_index", image=True),
)}
PARADIGM_PARTS = {p.key: p for p in (
    Paradigm("A", "VLA-OS-A (action only)"),
    Paradigm("I-I", "VLA-OS-I-I (integrated, implicit)", planning=True),
    Paradigm("I-E", "VLA-OS-I-E (integrated, explicit)", planning=True, explicit=True),
    Paradigm("H", "VLA-OS-H (hierarchical)", planning=True, hierarchical=True, starts_from="I-I"),
    Paradigm("DP", "Diffusion Policy (from scratch)", vlm=False),
    Paradigm("blind", "blind reference", vlm=False, reference=True),
    Paradigm("oracle", "state-oracle reference", vlm=False, reference=True),
    Paradigm("pixel", "pixel reference", vlm=False, reference=True),
)}
REFERENCES = tuple(k for k, p in PARADIGM_PARTS.items() if p.reference)   # instruments, not the paper's
PARADIGMS = tuple(PARADIGM_PARTS)
WITHOUT_VLM = tuple(k for k, p in PARADIGM_PARTS.items() if not p.vlm)   # nothing to caption-pretrain
WITHOUT_PLANS = tuple(k for k, p in PARADIGM_PARTS.items() if not p.planning)
PLANNING_PARADIGMS = tuple(k for k, p in PARADIGM_PARTS.items() if p.planning)
PLANS = tuple(REPRESENTATIONS)    # the paper's three, in the canonical order of a planning set: "L+V+IF"


def plans_of_kind(plans, *kinds: str) -> tuple[str, ...]:
    """The plans of a planning set whose Representation.kind is one of `kinds` ("image": a model planning one
    needs the frozen image tokenizer; "drawn": spatial tokens; "text")."""
    return tuple(p for p in plans if REPRESENTATIONS[p].kind in kinds)
PROMPT = "What action should the robot take to {instruction}?"   # how every model reads an instruction
SIZES = ("S", "B", "M", "L")
ACTION_LOSSES = ("l1", "flow")
PROTOCOLS = ("multitask", "continual")
# the tabletop suites (sim/tasks.py builds them): LIBERO's four and its pretraining suite, then the other families
SUITES = ("spatial", "object", "goal", "long", "pretrain", "3d", "assembly", "articulated", "deformable", "dual_arm")
TABLE1_SUITES = ("spatial", "object", "goal", "long")
ALL_PLAN_SETS = ("L", "V", "IF", "L+V", "L+IF", "V+IF", "L+V+IF")   # Table 2's columns


def prompt(instruction: str) -> str:
    return PROMPT.format(instruction=instruction.rstrip(". "))


def plans_label(plans) -> str:
    """("L", "IF") -> "L+IF"; () -> "none" (the label used in the results table)."""
    return "+".join(plans) if plans else "none"


def parse_plans(plans) -> tuple[str, ...]:
    """A planning set as a tuple in canonical order, from a tuple/list or a label like "IF+L" or "none"."""
    if isinstance(plans, str):
        plans = () if plans in ("", "none") else tuple(plans.split("+"))
    if not isinstance(plans, (tuple, list)):
        raise ConfigError(f"plans must be a tuple of {tuple(REPRESENTATIONS)} or a label like 'L+V', got {plans!r}")
    unknown = [p for p in plans if p not in REPRESENTATIONS]
    if unknown:
        raise ConfigError(f"plans has unknown planning representation(s) {unknown}; expected a subset of "
                          f"{tuple(REPRESENTATIONS)}")
    if len(set(plans)) != len(plans):
        raise ConfigError(f"plans lists a representation twice: {list(plans)}")
    return tuple(p for p in REPRESENTATIONS if p in plans)


def _task_order(v) -> bool:
    return isinstance(v, (tuple, list)) and all(isinstance(i, int) and not isinstance(i, bool) for i in v)


@dataclass(frozen=True)
class ContinualSettings(Config):
    """The continual protocol's settings (experiment/continual.py; None: its CONTINUAL default)."""
    points: int | None = setting(None, optional(integer(2)), absent=None)   # evaluation points per task, e = 0
                                                                              # included (3); LIBERO's runs have 11
    replay: int | None = setting(None, optional(integer(0)), absent=None)   # ER: samples per earlier task kept
                                                                              # (0: Sequential); LIBERO keeps 1000
    order: tuple[int, ...] | None = setting(None, optional(Rule(_task_order, "a list of task indices")),
                                            absent=None)   # the learning order (as the suite lists them)


@dataclass(frozen=True)
class PlanningPretrainSettings(Config):
    """Stage 1 of planning pretraining (runner.planning_stage; None: its default)."""
    demos_per_task: int | None = setting(None, optional(positive), absent=None)   # pretrain-suite demos (5)
    steps: int | None = setting(None, optional(positive), absent=None)            # (the spec's train_steps)


@dataclass(frozen=True)
class BottleneckSettings(Config):
    """The bottleneck study's evaluation (experiment/bottleneck.py): DCS / IFS per task."""
    seeds: int = setting(rule=positive)   # start-state seeds per task, from the evaluation seeds


@dataclass(frozen=True)
class PolicySettings(Config):
    """evaluate.Policy's options at evaluation."""
    execute: int | None = setting(None, optional(positive), absent=None)   # chunk steps run before replanning


def _of(cls) -> Rule:
    return optional(Rule(lambda v: isinstance(v, cls), f"a dict of {cls.__name__} fields"))


@dataclass(frozen=True)
class RunSettings(Config):
    """RunSpec.extra: what a run reads beyond the spec's own fields. Each is None when not set: then it is left
    out of the spec's dict, so of its config hash, and its reader's default applies (in parentheses)."""
    image_tokenizer_steps: int | None = setting(None, optional(positive), absent=None)   # IF's image tokenizer
                                                                                       # (train.IMAGE_TOKENIZER_STEPS)
    demo_noise: float | None = setting(None, optional(number(0.0, 1.0)), absent=None)   # DART noise of the demos (0)
    model: dict | None = setting(None, optional(mapping), absent=None)   # VLAConfig fields the spec does not set,
                                                                           # e.g. {"chunk": 4, "vlm": {"n_layers": 2}}
    train: dict | None = setting(None, optional(mapping), absent=None)   # TrainConfig fields, e.g. {"ema": 0.999}
    data: dict | None = setting(None, optional(mapping), absent=None)    # DatasetConfig fields, e.g. {"shift": 4}
    policy: PolicySettings | None = setting(None, _of(PolicySettings), absent=None)
    bottleneck: BottleneckSettings | None = setting(None, _of(BottleneckSettings), absent=None)   # evaluation only
    swap_instructions: bool | None = setting(None, optional(Rule(lambda v: v is True, "True")), absent=None)
    # True: every episode is told the next task's instruction (evaluation only: the model of the plain twin)
    planning_pretrain: PlanningPretrainSettings | None = setting(None, _of(PlanningPretrainSettings), absent=None)
    continual: ContinualSettings | None = setting(None, _of(ContinualSettings), absent=None)


@dataclass(frozen=True)
class RunSpec(Config):
    """One run: what to train, on what, with which budget, and how to evaluate it."""
    suite: str = setting(rule=text)
    paradigm: str = setting(rule=one_of(PARADIGMS))
    plans: tuple[str, ...] = ()
    size: str = setting("S", one_of(SIZES))
    action_loss: str = setting("l1", one_of(ACTION_LOSSES))
    data_fraction: float = setting(1.0, number(0, 1, low_open=True))
    seed: int = setting(0, integer(0))
    # budget
    train_steps: int = setting(1000, positive)
    batch_size: int = setting(32, positive)
    demos_per_task: int = setting(50, positive)
    episodes_per_task: int = setting(20, positive)
    # what every run reads about its data and evaluation
    image_size: int = setting(64, integer(8))            # camera resolution in pixels (both views)
    tasks_per_suite: int | None = setting(None, optional(positive))   # the suite's first N tasks (None: all)
    eval_max_steps: int | None = setting(None, optional(positive))    # cap on an evaluation episode's control
                                                                      # steps (None: the task's own)
    perturbations: dict = setting({}, mapping)   # {factor: strength} at evaluation only (eval_perturbations
                                                 # names the set)
    # study switches the findings select on (module docstring)
    planning_pretrain: bool = setting(False, boolean)
    eval_perturbations: str = setting("none", text)
    protocol: str = setting("multitask", one_of(PROTOCOLS))
    pretrained_vlm: str = ""           # id of the cached caption-pretrained VLM the run starts from ("": scratch)
    extra: RunSettings = setting(RunSettings(), Rule(lambda v: isinstance(v, RunSettings), "RunSettings"))
    # the run's other settings; a dict of RunSettings fields is read as one

    def __post_init__(self):
        object.__setattr__(self, "plans", parse_plans(self.plans))
        if isinstance(self.extra, dict):
            try:
                object.__setattr__(self, "extra", RunSettings.from_dict(self.extra))
            except ConfigError as error:
                raise ConfigError(f"extra: {error}") from None
        super().__post_init__()
        object.__setattr__(self, "data_fraction", float(self.data_fraction))
        if not isinstance(self.pretrained_vlm, str) or (self.pretrained_vlm and self.paradigm in WITHOUT_VLM):
            raise ConfigError(f"pretrained_vlm must be a pretrained VLM id (str) for a paradigm with a VLM, got "
                              f"{self.pretrained_vlm!r} for paradigm {self.paradigm}")
        if self.pretrained_vlm and not self.pretrained_vlm.startswith(f"{self.size}-"):
            raise ConfigError(f"pretrained_vlm={self.pretrained_vlm!r} is not a VLM of size {self.size} (its id "
                              f"starts with the size it was pretrained at); expected an id like '{self.size}-<hash>'")
        if self.paradigm in WITHOUT_PLANS and self.plans:
            raise ConfigError(f"paradigm {self.paradigm} has no planning heads; plans must be empty, got {self.plans}")
        if self.paradigm not in WITHOUT_PLANS and not self.plans:
            raise ConfigError(f"paradigm {self.paradigm} needs at least one planning representation of {PLANS}")
        if self.planning_pretrain and not self.plans:
            raise ConfigError("planning_pretrain=True needs a paradigm with planning heads")
        self._check_settings()
        try:
            json.dumps(self.to_dict(), allow_nan=False)
        except (TypeError, ValueError) as error:
            raise ConfigError("extra and perturbations must be JSON-serialisable (str keys, finite numbers): "
                              f"{error}") from None

    def _check_settings(self):
        """The settings in extra that only make sense with some of the spec's own fields."""
        extra = self.extra
        if extra.planning_pretrain is not None and not self.planning_pretrain:
            raise ConfigError(f"{self.label()}: extra['planning_pretrain'] sets stage 1 of planning pretraining, "
                              "but spec.planning_pretrain is False; expected both or neither")
        if extra.continual is not None and self.protocol != "continual":
            raise ConfigError(f"{self.label()}: extra['continual'] sets the continual protocol's evaluation points, "
                              f"but protocol is {self.protocol!r}; expected protocol='continual'")
        points = extra.continual.points if extra.continual else None
        if points is not None and points > self.train_steps + 1:
            raise ConfigError(f"{self.label()}: extra['continual']['points']={points}: expected an integer in "
                              f"[2, train_steps + 1 = {self.train_steps + 1}] (e = 0 and at least the task's end)")
        if extra.bottleneck is not None and not PARADIGM_PARTS[self.paradigm].planning:
            raise ConfigError(f"{self.label()}: extra['bottleneck'] needs a paradigm with planning heads "
                              f"{PLANNING_PARADIGMS}; {self.paradigm} has no DCS / IFS")

    def __hash__(self):
        return hash(self.config_hash())

    def config_hash(self) -> str:
        payload = json.dumps({"schema_version": SCHEMA_VERSION, "spec": self.to_dict()},
                             sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(payload.encode()).hexdigest()[:16]

    def training_spec(self) -> "RunSpec":
        """The spec of what this run trains: perturbations and the bottleneck study (extra.bottleneck) act
        at evaluation only, as does extra.swap_instructions, so such a spec trains (and shares the folder of)
        its plain twin, and evaluating a model under perturbation or at subtask starts costs no second training
        run (notebook 03 scores the models notebook 01 trained). Not under the continual protocol, whose
        evaluations choose the checkpoint each task carries forward: there every run trains a model of its own."""
        if self.protocol == "continual":
            return self
        extra = dataclasses.replace(self.extra, bottleneck=None, swap_instructions=None)
        return dataclasses.replace(self, perturbations={}, eval_perturbations="none", extra=extra)

    def label(self) -> str:
        """Human-readable name, e.g. "long I-E L+V S seed1"."""
        plans = f" {plans_label(self.plans)}" if self.plans else ""
        return f"{self.suite} {self.paradigm}{plans} {self.size} seed{self.seed}"


def plans_from_cli(text: str) -> tuple[str, ...]:
    """A command line's planning set ("L,V,IF", "L+V" or "none") in canonical order."""
    return parse_plans(text.replace(",", "+").replace(" ", ""))
