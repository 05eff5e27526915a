"""The settings of `bench learn` (bench/learn.py is its command line, bench/curves.py runs them): a configuration
under test (LearnConfig, parsed from JSON and refused by name when a key is unknown), the bench's own settings
(BenchSettings) and the reference policies' configurations. Light: no torch, no simulator.
"""
import json
from dataclasses import dataclass, fields
from pathlib import Path

from vlaos_core.config import Config, ConfigError, Rule, mapping, optional, positive, setting, text
from vlaos_core.experiment.profiles import RECIPE, get_profile
from vlaos_core.spec import REFERENCES

POLICY_KEYS = ("execute",)
PRETRAIN_KEYS = ("demos_per_task", "steps")


def _object_with(keys) -> Rule:
    return Rule(lambda v: isinstance(v, dict) and set(v) <= set(keys), f"an object with keys among {list(keys)}")


@dataclass
class LearnConfig(Config):
    name: str = setting(rule=text)
    note: str = ""                 # what this configuration changes, for the ablation table
    paradigm: str = "A"
    plans: str = ""
    size: str = "S"
    action_loss: str = "l1"
    batch_size: int = setting(16, positive)
    threads: int = setting(1, positive)
    model: dict = setting({}, mapping)
    train: dict = setting({}, mapping)
    data: dict = setting({}, mapping)
    policy: dict = setting({}, _object_with(POLICY_KEYS))
    vlm_pretrain: dict | None = setting(None, optional(_object_with(PRETRAIN_KEYS)))
    demo_noise: float = 0.0        # DART noise of the demonstrations (a demo file of its own)
    steps: int | None = setting(None, optional(positive))   # a fixed step count instead of what the CPU budget buys

    @classmethod
    def parse(cls, given) -> "LearnConfig":
        """A configuration from a JSON object (dict or text), refusing unknown keys and bad values by name."""
        if isinstance(given, str):
            try:
                given = json.loads(given)
            except json.JSONDecodeError as error:
                raise ValueError(f"bench learn configuration {given!r} is not JSON: {error}") from None
        if not isinstance(given, dict) or "name" not in given:
            raise ValueError(f"bench learn configuration {given!r}: expected a JSON object with a 'name' and "
                             f"any of {[f.name for f in fields(cls)][1:]}")
        try:
            return cls.from_dict(given)
        except ConfigError as error:
            raise ValueError(f"bench learn configuration {given['name']!r}: {error}") from None


REFERENCE_STEPS = 10_000   # blind and oracle: about 35 CPU-seconds; the oracle on long needs them (3,000: 2 of 50)
FLAT_REFERENCES = ("blind", "oracle")   # drawn as a level with its band (learning_curves.png)
REFERENCE_NOTES = {"blind": "reference: pose, gripper and task index, no image",
                   "oracle": "reference: blind + the simulator's object positions and articulation angles",
                   "pixel": "reference: blind + a conv net with spatial-softmax keypoints per camera"}


def reference_configs(names: str) -> list[LearnConfig]:
    """The reference policies named (comma-separated, from REFERENCES) on the kit's recipe and quick's batch."""
    wanted = [n.strip() for n in names.split(",") if n.strip()]
    unknown = [n for n in wanted if n not in REFERENCES]
    if unknown or not wanted:
        raise ValueError(f"--references {names!r}: unknown reference(s) {unknown}; expected a comma-separated "
                         f"subset of {','.join(REFERENCES)}")
    return [LearnConfig(name=f"{name} reference", note=REFERENCE_NOTES[name], paradigm=name,
                        batch_size=get_profile("quick").batch_size, train=dict(RECIPE["train"]),
                        data=dict(RECIPE["data"]), steps=None if name == "pixel" else REFERENCE_STEPS)
            for name in wanted]


@dataclass
class BenchSettings:
    suite: str = "goal"
    tasks: int = 2                 # the suite's first N tasks
    demos_per_task: int = 50
    image_size: int = 64
    budget_min: float = 5.0        # training CPU-minutes per configuration
    evals: int = 5                 # evaluation points along the way (the last at the end of the budget)
    episodes: int = 20             # per task and evaluation point
    eval_max_steps: int | None = None
    n_envs: int = 8
    seed: int = 0
    amortise_over: int = 10        # runs sharing one pretrained VLM
    probe_steps: int = 6           # timed steps that size the budget


def config_list(values: list[str]) -> list[LearnConfig]:
    """--config / --compare values: JSON objects, or @file holding one object, a list of them, or the
    configs.json a bench wrote (so a report's own file reruns it)."""
    parsed = []
    for value in values:
        if value.startswith("@"):
            path = Path(value[1:])
            if not path.is_file():
                raise ValueError(f"bench learn: configuration file {path} does not exist")
            loaded = json.loads(path.read_text())
            if isinstance(loaded, dict) and "configs" in loaded:
                loaded = loaded["configs"]
            parsed += [LearnConfig.parse(c) for c in (loaded if isinstance(loaded, list) else [loaded])]
        else:
            parsed.append(LearnConfig.parse(value))
    return distinct(parsed)


def seed_list(text: str) -> list[int]:
    try:
        seeds = [int(part) for part in text.split(",")]
    except ValueError:
        seeds = []
    if not seeds or min(seeds) < 0 or len(set(seeds)) != len(seeds):
        raise ValueError(f"--seeds {text!r}: expected distinct integers >= 0, comma-separated (e.g. 0,1,2)")
    return seeds


def distinct(configs: list[LearnConfig]) -> list[LearnConfig]:
    names = [c.name for c in configs]
    if len(set(names)) != len(names):
        raise ValueError(f"bench learn: configuration names must be distinct, got {names}")
    return configs
