"""The one config mechanism (vlaos_core/config.py) and the typed run settings (spec.RunSettings) built on it."""
import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path

import pytest

from vlaos_core.config import Config, ConfigError, integer, one_of, optional, setting
from vlaos_core.experiment.results import ResultRecord
from vlaos_core.spec import ContinualSettings, RunSettings, RunSpec

REPO = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class Inner(Config):
    order: tuple[int, ...] | None = setting(None, absent=None)


@dataclass(frozen=True)
class Outer(Config):
    width: int = setting(rule=integer(1))
    loss: str = setting("l1", one_of(("l1", "flow")))
    views: tuple[str, ...] = ("a", "b")
    gate: bool = setting(False, absent=False)           # "added later"
    inner: Inner | None = setting(None, absent=None)
    depth: int | None = setting(None, optional(integer(2)))


def test_a_field_that_breaks_its_rule_is_named_with_its_value_and_what_was_expected():
    with pytest.raises(ConfigError, match=r"Outer.width=0: expected an integer >= 1"):
        Outer(width=0)
    with pytest.raises(ConfigError, match=r"Outer.width=True: expected an integer >= 1"):   # a bool is no count
        Outer(width=True)
    with pytest.raises(ConfigError, match=r"Outer.loss='mse': expected one of \('l1', 'flow'\)"):
        Outer(width=2, loss="mse")
    with pytest.raises(ConfigError, match=r"Outer.depth=1: expected None or an integer >= 2"):
        Outer(width=2, depth=1)


def test_to_dict_leaves_out_absent_fields_and_from_dict_rebuilds_tuples_and_nested_configs():
    plain = Outer(width=2)
    assert plain.to_dict() == {"width": 2, "loss": "l1", "views": ["a", "b"], "depth": None}   # no gate, no inner
    full = Outer(width=2, gate=True, inner=Inner(order=(1, 0)))
    data = json.loads(json.dumps(full.to_dict()))
    assert data["gate"] is True and data["inner"] == {"order": [1, 0]}
    assert Outer.from_dict(data) == full and isinstance(Outer.from_dict(data).inner.order, tuple)


def test_from_dict_refuses_unknown_and_missing_fields_naming_them():
    with pytest.raises(ConfigError, match=r"Outer has no field\(s\) \['wdith'\]; expected keys among \['width'"):
        Outer.from_dict({"wdith": 2})
    with pytest.raises(ConfigError, match=r"Outer is missing required field\(s\) \['width'\]"):
        Outer.from_dict({"loss": "l1"})
    with pytest.raises(ConfigError, match="must be read from a dict of its fields, got list"):
        Outer.from_dict([2])


def test_a_spec_reads_its_extra_dict_as_typed_settings_and_writes_back_the_same_dict():
    given = {"data": {"shift": 4}, "continual": {"points": 3, "order": [1, 0]}, "swap_instructions": True}
    spec = RunSpec(suite="long", paradigm="A", protocol="continual", extra=given)
    assert isinstance(spec.extra, RunSettings) and spec.extra.continual == ContinualSettings(points=3, order=(1, 0))
    assert spec.extra.data == {"shift": 4} and spec.extra.bottleneck is None and spec.extra.demo_noise is None
    assert spec.to_dict()["extra"] == given                       # so the config hash is the dict's, as before
    assert RunSpec.from_dict(json.loads(json.dumps(spec.to_dict()))) == spec
    same = dataclasses.replace(spec, extra=RunSettings.from_dict(given))
    assert same.config_hash() == spec.config_hash()


def test_evaluation_only_settings_leave_the_training_spec():
    spec = RunSpec(suite="long", paradigm="I-E", plans=("L",), extra={"bottleneck": {"seeds": 2},
                                                                      "swap_instructions": True, "demo_noise": 0.1})
    twin = spec.training_spec()
    assert twin.extra == RunSettings(demo_noise=0.1) and twin.config_hash() != spec.config_hash()


def test_every_committed_record_still_reads_with_its_stored_config_hash():
    paths = sorted((REPO / "figures").glob("**/records/*.json"))
    assert len(paths) > 100, "expected the committed records under figures/<profile>/records/"
    for path in paths:
        data = json.loads(path.read_text())
        record = ResultRecord.from_dict(data)   # raises RecordError when the rebuilt spec hashes otherwise
        assert record.config_hash == data["config_hash"], path.name
