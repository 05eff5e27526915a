"""One mechanism for the kit's config dataclasses: a field declares its rule, `Config` checks and serialises.

    @dataclass
    class HeadConfig(Config):
        dim: int = setting(64, positive)                     # checked in __post_init__
        loss: str = setting("l1", one_of(("l1", "flow")))
        gate: bool = setting(False, boolean, absent=False)   # added later: left out of to_dict while False

`Config.__post_init__` checks every field that declares a rule and raises ConfigError naming the class, the
field, the value and what was expected; a class with checks across fields calls `super().__post_init__()`
first. `to_dict` writes plain JSON values (tuples as lists, nested configs as dicts) and leaves out each field
whose value equals its `absent` marker, so a field added later keeps the dicts, and the config hashes built
from them, of configs that do not use it. `from_dict` refuses unknown keys and rebuilds tuples and nested
configs from their annotations.
"""
import dataclasses
import math
import typing
from dataclasses import dataclass, field
from numbers import Real


class ConfigError(ValueError):
    """A configuration (RunSpec, VLAConfig, a profile, a bench configuration) has a value the kit does not accept."""


@dataclass(frozen=True)
class Rule:
    """What a field accepts: `ok(value)` and the words of the error message."""
    ok: typing.Callable[[object], bool]
    expected: str


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def integer(lowest: int) -> Rule:
    return Rule(lambda v: _is_int(v) and v >= lowest, f"an integer >= {lowest}")


def number(low: float, high: float = math.inf, low_open: bool = False, high_open: bool = False) -> Rule:
    def ok(v):
        return (isinstance(v, Real) and not isinstance(v, bool) and (low < v if low_open else low <= v)
                and (v < high if high_open else v <= high))
    if high == math.inf:
        return Rule(ok, f"a number {'>' if low_open else '>='} {low}")
    return Rule(ok, f"a number in {'(' if low_open else '['}{low}, {high}{')' if high_open else ']'}")


def one_of(options) -> Rule:
    options = tuple(options)
    return Rule(lambda v: v in options, f"one of {options}")


def optional(rule: Rule) -> Rule:
    return Rule(lambda v: v is None or rule.ok(v), f"None or {rule.expected}")


boolean = Rule(lambda v: isinstance(v, bool), "True or False")
positive = integer(1)
text = Rule(lambda v: isinstance(v, str) and bool(v), "a non-empty string")
mapping = Rule(lambda v: isinstance(v, dict), "a dict")

_ABSENT = object()


def setting(default=dataclasses.MISSING, rule: Rule | None = None, absent=_ABSENT):
    """A dataclass field with a default (none: a required field), the rule its values follow, and optionally
    the value that means "not set" (left out of to_dict). Mutable defaults (dict, list) are copied per instance."""
    metadata = {"rule": rule, "absent": absent}
    if isinstance(default, (dict, list)):
        return field(default_factory=lambda: type(default)(default), metadata=metadata)
    return field(default=default, metadata=metadata)


class Config:
    """Base of a config dataclass: rule checks, to_dict and from_dict (module docstring)."""

    def __post_init__(self):
        for f in dataclasses.fields(self):
            rule = f.metadata.get("rule")
            value = getattr(self, f.name)
            if rule is not None and not rule.ok(value):
                raise ConfigError(f"{type(self).__name__}.{f.name}={value!r}: expected {rule.expected}")

    def to_dict(self) -> dict:
        out = {}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            absent = f.metadata.get("absent", _ABSENT)
            if absent is not _ABSENT and value == absent:
                continue
            out[f.name] = _plain(value)
        return out

    @classmethod
    def from_dict(cls, data: dict):
        if not isinstance(data, dict):
            raise ConfigError(f"{cls.__name__} must be read from a dict of its fields, got {type(data).__name__}")
        names = [f.name for f in dataclasses.fields(cls)]
        unknown = sorted(set(data) - set(names))
        if unknown:
            raise ConfigError(f"{cls.__name__} has no field(s) {unknown}; expected keys among {names}")
        missing = [f.name for f in dataclasses.fields(cls) if f.name not in data
                   and f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING]
        if missing:
            raise ConfigError(f"{cls.__name__} is missing required field(s) {missing}")
        hints = typing.get_type_hints(cls)
        return cls(**{k: _typed(v, hints[k]) for k, v in data.items()})


def _plain(value):
    if isinstance(value, Config):
        return value.to_dict()
    if isinstance(value, (tuple, list)):
        return [_plain(v) for v in value]
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    return value


def _typed(value, hint):
    """A JSON value as the annotation `hint` wants it: lists -> tuples, dicts -> nested configs."""
    options = typing.get_args(hint) if typing.get_origin(hint) in (typing.Union, _UnionType) else (hint,)
    for option in options:
        base = typing.get_origin(option) or option
        if isinstance(value, list) and base is tuple:
            return tuple(value)
        if isinstance(value, dict) and isinstance(base, type) and issubclass(base, Config):
            return base.from_dict(value)
    return value


_UnionType = type(int | None)
