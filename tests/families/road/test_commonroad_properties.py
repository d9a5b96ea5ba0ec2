"""Property tests of the CommonRoad reader on damaged copies of the shipped files.

Oracle: a truncated file never loads, and a mutated one (a number, an attribute or an element changed,
removed or repeated) either loads as a ``RoadScenario`` or raises ``CommonRoadError`` (the project's own
error type) whose message names the file; never an exception from deep inside numpy or commonroad-io.
"""

from __future__ import annotations

import copy
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

pytest.importorskip("commonroad", reason="the CommonRoad tests need the extra: pip install -e '.[dev,commonroad]'")

from lxml import etree  # noqa: E402  (commonroad-io depends on lxml)

from pa_compare.families.road.commonroad import CommonRoadError, load_commonroad  # noqa: E402
from pa_compare.families.road.scenario import RoadScenario  # noqa: E402

DATA = Path(__file__).resolve().parents[2] / "data" / "commonroad"
FILES = sorted(DATA.glob("*.xml"))
DOCUMENTS = {path.name: path.read_bytes() for path in FILES}
SETTINGS = settings(
    max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture]
)
# Replacement texts: not numbers, non-finite, negative, huge (a lanelet millions of km long), tiny, empty.
TOKENS = ["nan", "inf", "-inf", "-1", "0", "1e400", "abc", "", "99999999999999999999", "-0.5", "1e-300", "7", "2"]
REPLACEMENTS = st.sampled_from(TOKENS) | st.floats(allow_nan=False).map(repr) | st.text(max_size=5)


def test_the_shipped_files_load():
    # The mutation tests start from files that load; otherwise every mutant would fail trivially.
    for path in FILES:
        assert isinstance(load_commonroad(path), RoadScenario)


@SETTINGS
@given(name=st.sampled_from(sorted(DOCUMENTS)), fraction=st.floats(min_value=0.0, max_value=1.0, exclude_max=True))
def test_a_truncated_file_is_refused_naming_it(tmp_path_factory, name, fraction):
    document = DOCUMENTS[name]
    end = document.rindex(b"</commonRoad>")  # cut anywhere before the closing root tag
    path = tmp_path_factory.mktemp("truncated") / name
    path.write_bytes(document[: int(fraction * end)])
    with pytest.raises(CommonRoadError) as raised:
        load_commonroad(path)
    assert str(raised.value).startswith(f"{path}: ")
    assert "\n" not in str(raised.value)


def mutate(document: bytes, data) -> bytes:
    """One damage, drawn with ``data``: a leaf's text, an attribute, or an element removed or doubled."""
    root = etree.fromstring(document)
    elements = [node for node in root.iter() if isinstance(node.tag, str)][1:]
    kind = data.draw(st.sampled_from(["text", "attribute", "remove", "repeat"]), label="damage")
    if kind == "text":
        leaves = [node for node in elements if len(node) == 0 and (node.text or "").strip()]
        node = data.draw(st.sampled_from(leaves), label="leaf")
        node.text = data.draw(REPLACEMENTS, label="text")
    elif kind == "attribute":
        node = data.draw(st.sampled_from([node for node in elements if node.attrib]), label="element")
        attribute = data.draw(st.sampled_from(sorted(node.attrib)), label="attribute")
        node.set(attribute, data.draw(REPLACEMENTS.filter(lambda text: "\x00" not in text), label="value"))
    elif kind == "remove":
        node = data.draw(st.sampled_from(elements), label="element")
        node.getparent().remove(node)
    else:
        node = data.draw(st.sampled_from(elements), label="element")
        node.addnext(copy.deepcopy(node))
    return etree.tostring(root, xml_declaration=True, encoding="UTF-8")


@SETTINGS
@given(name=st.sampled_from(sorted(DOCUMENTS)), data=st.data())
def test_a_mutated_file_loads_or_is_refused_naming_it(tmp_path_factory, name, data):
    try:
        document = mutate(DOCUMENTS[name], data)
    except ValueError:  # lxml refuses some texts (control characters): not a file anyone can write
        return
    path = tmp_path_factory.mktemp("mutated") / name
    path.write_bytes(document)
    try:
        scenario = load_commonroad(path)
    except CommonRoadError as error:
        assert str(error).startswith(f"{path}: ")
        assert "\n" not in str(error)
    else:
        assert isinstance(scenario, RoadScenario)


def test_a_lanelet_millions_of_km_long_is_refused_naming_it(tmp_path):
    # Found by the mutation test: a mistyped coordinate made the route resampler ask numpy for 1e20 points.
    document = DOCUMENTS["minimal.xml"].replace(b"<x>100</x>", b"<x>99999999999999999999</x>", 1)
    path = tmp_path / "minimal.xml"
    path.write_bytes(document)
    with pytest.raises(CommonRoadError, match=r"lanelet 2: its centre line is 5e\+19 m long"):
        load_commonroad(path)
