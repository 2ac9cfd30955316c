"""Scenario configuration: strict keys, one-line errors naming the key, --set parsing."""

import pytest

from manipgraph.errors import ConfigError
from manipgraph.scenarios.can.config import CanConfig
from manipgraph.scenarios.config import build_config, config_digest, known_keys, parse_overrides
from manipgraph.scenarios.rubiks.config import RubiksConfig


def test_set_values_are_parsed_as_json_then_strings():
    assert parse_overrides(["a.b=1", "c=true", "d=[1, 2]", "e=hello"]) == {
        "a": {"b": 1}, "c": True, "d": [1, 2], "e": "hello"}


def test_nested_override_reaches_the_sub_model_and_keeps_its_other_defaults():
    cfg = build_config(RubiksConfig, {}, ["errors.tof_sigma=0.002", "scan.readings=30"])
    assert cfg.errors.tof_sigma == 0.002 and cfg.scan.readings == 30
    assert cfg.errors.regrasp_sigma == RubiksConfig().errors.regrasp_sigma


def test_unknown_key_is_a_config_error_naming_it():
    with pytest.raises(ConfigError, match="unknown config key 'errors.tof_sgima'"):
        build_config(RubiksConfig, {}, ["errors.tof_sgima=0.002"])
    with pytest.raises(ConfigError, match="'bogus'"):
        build_config(RubiksConfig, {}, ["bogus=1"])


def test_bad_value_is_a_config_error_naming_the_key():
    with pytest.raises(ConfigError, match="errors.tof_sigma"):
        build_config(RubiksConfig, {}, ["errors.tof_sigma=-1"])
    with pytest.raises(ConfigError, match="scan.readings"):
        build_config(RubiksConfig, {}, ["scan.readings=many"])
    with pytest.raises(ConfigError, match="max_turns"):
        build_config(RubiksConfig, {}, ["min_turns=10", "max_turns=5"])


@pytest.mark.parametrize(("cls", "item", "key"), [
    (CanConfig, "graph.point_k=Infinity", "graph.point_k"),  # only gt=0: infinity passed before
    (RubiksConfig, "graph.robust_k=-Infinity", "graph.robust_k"),
    (RubiksConfig, "estimator.isam2.wildfire_threshold=NaN", "estimator.isam2.wildfire_threshold"),
    (CanConfig, "workspace_center=[0.6, NaN, 0.8]", "workspace_center.1"),  # unconstrained tuple
])
def test_infinity_and_nan_are_one_line_config_errors(cls, item, key):
    with pytest.raises(ConfigError, match=rf"config key '{key}': Input should be a finite number") as info:
        build_config(cls, {}, [item])
    assert "\n" not in str(info.value)


def test_range_pairs_accept_equal_ends_and_name_both_fields():
    assert build_config(RubiksConfig, {}, ["min_turns=7", "max_turns=7"]).max_turns == 7
    with pytest.raises(ConfigError, match=r"'placement.depth_max'.*depth_max \(0.03\) must be ≥ depth_min \(0.031\)"):
        build_config(CanConfig, {}, ["placement.depth_min=0.031", "placement.depth_max=0.03"])


def test_error_message_is_one_line():
    with pytest.raises(ConfigError) as info:
        build_config(RubiksConfig, {}, ["solver=magic"])
    assert "\n" not in str(info.value) and "solver" in str(info.value)


@pytest.mark.parametrize("item", ["noequals", "=3", "a..b=1"])
def test_malformed_set_item(item):
    with pytest.raises(ConfigError, match="KEY=VALUE"):
        parse_overrides([item])


def test_methods_accept_a_comma_list_and_batch_needs_online():
    assert build_config(RubiksConfig, {}, ["methods=baseline,pretouch_reset"]).methods == ("baseline", "pretouch_reset")
    with pytest.raises(ConfigError, match="graph_online"):
        build_config(RubiksConfig, {}, ["methods=baseline,graph_batch"])


def test_digest_changes_with_any_value_and_the_seed():
    a = build_config(RubiksConfig)
    b = build_config(RubiksConfig, {}, ["errors.spurious_rate=0.01"])
    assert config_digest("rubiks", a, 0) == config_digest("rubiks", build_config(RubiksConfig), 0)
    assert config_digest("rubiks", a, 0) != config_digest("rubiks", b, 0)
    assert config_digest("rubiks", a, 0) != config_digest("rubiks", a, 1)


def test_known_keys_are_dotted():
    keys = known_keys(RubiksConfig)
    assert "errors.tof_sigma" in keys and "scan.readings" in keys and "methods" in keys


# ------------------------------------------------------------------ object
def test_object_spec_from_a_string_a_name_or_a_path():
    from manipgraph.scenarios.config import ObjectSpec

    assert ObjectSpec.model_validate("duck").name == "duck"
    assert ObjectSpec.model_validate("/data/thing.urdf").path == "/data/thing.urdf"
    cfg = build_config(CanConfig, {}, ["object.path=/data/can.stl", "object.units=mm", "object.scale=[1, 1, 2]",
                                       "object.symmetry=cylinder_z"])
    assert cfg.object.scale == (1.0, 1.0, 2.0) and cfg.object.name is None
    assert "object.path" in known_keys(CanConfig)


@pytest.mark.parametrize(("items", "match"), [
    (["object=/data/can.obj"], "object.units is required"),
    (["object=sofa"], "unknown object 'sofa'"),
    (["object.name=duck", "object.units=mm"], "apply only to object.path"),
    (["object.path=/x.urdf", "object.scale=2"], "URDF's coordinates are metres"),
    (["object.path=/x.obj", "object.name=duck", "object.units=m"], "exactly one"),
])
def test_object_spec_mistakes_are_config_errors_naming_the_key(items, match):
    with pytest.raises(ConfigError, match=match):
        build_config(CanConfig, {}, items)


def test_object_spec_load_failure_is_a_config_error(tmp_path):
    cfg = build_config(CanConfig, {}, [f"object.path={tmp_path / 'nope.obj'}", "object.units=mm"])
    with pytest.raises(ConfigError, match="config key 'object'.*does not exist"):
        cfg.object.load()
