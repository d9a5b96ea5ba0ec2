"""Property tests of the config mapping (``pa_compare.experiment.config.apply_overrides``).

Oracle: whatever nested mapping a config file holds, applying it either gives a config of the same type
or raises ``ValueError``/``KeyError`` whose message names a key of the mapping; never another exception.
Unknown keys and values of the wrong kind, placed anywhere in the nesting, name their dotted path.
"""

from __future__ import annotations

import dataclasses

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pa_compare.experiment.config import ConfigError, apply_overrides
from pa_compare.families.road.scenario import make_road_scenario
from pa_compare.families.single_agent.scenario import SingleAgentScenario
from pa_compare.families.swapping.scenario import make_swap_scenario

CONFIGS = {
    "single-agent": SingleAgentScenario(),
    "swap-sym": make_swap_scenario("swap-sym"),
    "t-junction": make_road_scenario("t-junction"),
}
SETTINGS = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])

# What a TOML document can hold: booleans, 64-bit integers, floats (nan and inf included), strings,
# arrays and tables.
SCALARS = st.one_of(
    st.booleans(),
    st.integers(min_value=-(2**63), max_value=2**63 - 1),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=8),
)
VALUES = st.recursive(
    SCALARS,
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(min_size=1, max_size=6), inner, max_size=3),
    max_leaves=8,
)


def settable(config) -> list[str]:
    return [field.name for field in dataclasses.fields(config) if field.init]


def table_paths(config, prefix=()) -> list[tuple[str, ...]]:
    """Dotted paths of every nested dataclass (the tables a config file can hold), the top included."""
    paths = [prefix]
    for name in settable(config):
        value = getattr(config, name)
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            paths += table_paths(value, (*prefix, name))
    return paths


def resolve(config, path):
    for name in path:
        config = getattr(config, name)
    return config


def nest(path, leaf):
    for name in reversed(path):
        leaf = {name: leaf}
    return leaf


def paths_of(mapping, prefix="") -> set[str]:
    """Every dotted key path of a nested mapping (``cost``, ``cost.discount``, ...)."""
    paths = set()
    for key, value in mapping.items():
        paths.add(f"{prefix}{key}")
        if isinstance(value, dict):
            paths |= paths_of(value, f"{prefix}{key}.")
    return paths


@pytest.mark.parametrize("name", CONFIGS)
@SETTINGS
@given(data=st.data())
def test_an_unknown_key_anywhere_is_named_with_its_path(name, data):
    config = CONFIGS[name]
    path = data.draw(st.sampled_from(table_paths(config)), label="table")
    table = resolve(config, path)
    key = data.draw(st.text(min_size=1, max_size=10).filter(lambda k: k not in settable(table)), label="key")
    value = data.draw(VALUES, label="value")
    with pytest.raises(ConfigError) as raised:
        apply_overrides(config, nest(path, {key: value}))
    dotted = ".".join((*path, key))
    assert str(raised.value).startswith(f"{dotted}: unknown setting; valid: ")
    assert ", ".join(sorted(settable(table))) in str(raised.value)


def wrong_kind(default):
    """Values of another kind than ``default``'s (a number for a table, text for a number, ...)."""
    if dataclasses.is_dataclass(default) or isinstance(default, dict):
        return SCALARS | st.lists(SCALARS, max_size=3)
    if isinstance(default, bool):
        return st.integers() | st.text() | st.lists(SCALARS, max_size=2) | st.dictionaries(st.text(), SCALARS)
    if isinstance(default, (int, float)):
        return st.text() | st.booleans() | st.lists(SCALARS, max_size=2) | st.dictionaries(st.text(), SCALARS)
    if isinstance(default, str):
        return st.integers() | st.floats() | st.booleans() | st.lists(SCALARS, max_size=2)
    if isinstance(default, tuple):
        return SCALARS | st.dictionaries(st.text(), SCALARS, max_size=2)
    return st.nothing()


def typed_fields(config, prefix=()) -> list[tuple[tuple[str, ...], object]]:
    """``(dotted path, default)`` of every setting whose kind ``apply_overrides`` checks."""
    found = []
    for name in settable(config):
        value = getattr(config, name)
        path = (*prefix, name)
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            found.append((path, value))
            found += typed_fields(value, path)
        elif isinstance(value, (bool, int, float, str, tuple, dict)):
            found.append((path, value))
    return found


@pytest.mark.parametrize("name", CONFIGS)
@SETTINGS
@given(data=st.data())
def test_a_value_of_the_wrong_kind_is_named_with_its_path(name, data):
    config = CONFIGS[name]
    path, default = data.draw(st.sampled_from(typed_fields(config)), label="setting")
    value = data.draw(wrong_kind(default), label="value")
    with pytest.raises(ConfigError) as raised:
        apply_overrides(config, nest(path, value))
    assert str(raised.value).startswith(f"{'.'.join(path)}: expected ")


def overrides_for(config, depth=0):
    """Nested mappings whose keys are mostly real settings (so values reach the dataclass checks) and
    sometimes not, with values of any TOML kind."""
    names = settable(config)

    def value_for(key):
        default = getattr(config, key, None)
        if depth < 2 and dataclasses.is_dataclass(default) and not isinstance(default, type):
            return overrides_for(default, depth + 1) | VALUES
        return VALUES

    key = st.sampled_from(names) | st.text(min_size=1, max_size=6)
    return st.lists(key, max_size=4, unique=True).flatmap(
        lambda keys: st.fixed_dictionaries({k: value_for(k) for k in keys})
    )


@pytest.mark.parametrize("name", CONFIGS)
@SETTINGS
@given(data=st.data())
def test_any_nested_mapping_applies_or_fails_naming_one_of_its_keys(name, data):
    config = CONFIGS[name]
    overrides = data.draw(overrides_for(config), label="overrides")
    try:
        result = apply_overrides(config, overrides)
    except (ValueError, KeyError) as error:
        # The message leads with the dotted path of a key it holds (``cost.discount: ...``).
        message = str(error)
        assert any(message.startswith((f"{path}:", f"{path},", f"{path} ")) for path in paths_of(overrides)), message
    else:
        assert type(result) is type(config)


def test_a_list_where_the_road_scenario_needs_vehicles_is_named():
    # Found by the property above: RoadScenario's own check raised AttributeError on numbers.
    with pytest.raises(ConfigError, match=r"^vehicles: "):
        apply_overrides(CONFIGS["t-junction"], {"vehicles": [1.5, 2.0]})
