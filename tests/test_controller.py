"""The controller file (schema robotctl/controller v1): round trip, validation naming the field, body checks."""

from __future__ import annotations

import copy
import json
import math

import numpy as np
import pytest

from robotctl.core.body import load_body
from robotctl.core.controller import (
    Controller,
    ControllerError,
    load_controller,
    parse_controller,
)
from robotctl.core.cpg import Cpg, cpg_matrix
from robotctl.core.topology import topology


@pytest.fixture(scope="module")
def spider9():
    return topology(load_body("spider9"))


@pytest.fixture(scope="module")
def gecko7():
    return topology(load_body("gecko7"))


@pytest.fixture
def controller(spider9):
    rng = np.random.default_rng(42)
    weights = rng.uniform(-1.5, 1.5, spider9.n_weights)
    return Controller(
        topology=spider9,
        weights=weights,
        direction_deg=40.0,
        amplitude_rad=1.0,
        rate_hz=50.0,
        provenance={"learner": "bo", "seed": 3, "fitness": 0.4321, "notes": ["a", "b"]},
    )


@pytest.fixture
def good(controller) -> dict:
    """The controller's file as a dict, to break one field at a time."""
    return json.loads(controller.dumps())


def refused(data, *fragments: str) -> str:
    """Parse a broken file; assert it is refused with a ControllerError naming every fragment."""
    text = data if isinstance(data, str) else json.dumps(data)
    with pytest.raises(ControllerError) as info:
        parse_controller(text, source="bad.json")
    message = str(info.value)
    assert "bad.json" in message
    for fragment in fragments:
        assert fragment in message, message
    return message


# --- round trip --------------------------------------------------------------------------------------------------


def test_topology_of_spider9_has_table_2_weight_count(spider9):
    assert len(spider9.oscillators) == 8 and len(spider9.couplings) == 10
    assert spider9.n_weights == 18


def test_round_trip_through_the_file(controller, spider9):
    text = controller.dumps()
    back = parse_controller(text)
    np.testing.assert_array_equal(back.weights, controller.weights)  # JSON floats round-trip exactly
    assert back.weights.dtype == float
    assert back.topology == spider9
    assert back.body_name == "spider9"
    assert back.fingerprint == spider9.fingerprint == controller.fingerprint
    assert back.direction_deg == 40.0
    assert back.rate_hz == 50.0
    assert back.amplitude_rad == 1.0
    assert back.provenance == controller.provenance
    # and a second trip gives the identical text
    assert back.dumps() == text


def test_round_trip_through_a_file_on_disk(controller, tmp_path):
    path = tmp_path / "c.json"
    controller.save(path)
    back = load_controller(path)
    np.testing.assert_array_equal(back.weights, controller.weights)
    assert back.fingerprint == controller.fingerprint
    assert back.provenance == controller.provenance


def test_file_carries_schema_topology_and_output(good, spider9):
    assert good["schema"] == "robotctl/controller" and good["version"] == 2  # version 2: joint axes in the fingerprint
    assert good["body"] == {"name": "spider9", "fingerprint": spider9.fingerprint}
    assert len(good["oscillators"]) == 8
    assert [tuple(o["axis"]) for o in good["oscillators"]] == [o.axis for o in spider9.oscillators]
    assert [o["output"] for o in good["oscillators"]] == list(range(8))
    assert good["couplings"] == [list(c) for c in spider9.couplings]
    assert good["output"] == {"function": "tanh", "amplitude_rad": 1.0}


def test_integer_numbers_are_accepted(good):
    good["weights"] = [1] * len(good["weights"])
    good["direction_deg"] = -90
    good["control_rate_hz"] = 20
    c = parse_controller(json.dumps(good))
    assert c.weights.tolist() == [1.0] * 18
    assert c.direction_deg == -90.0 and c.rate_hz == 20.0


# --- bad files: each refused with the field named ----------------------------------------------------------------


@pytest.mark.parametrize("count", [0, 17, 19])
def test_wrong_weight_count(good, count):
    good["weights"] = [0.5] * count
    refused(good, "'weights'", "expected 18", f"got {count}")


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), float("-inf")])
def test_non_finite_weight(good, bad):
    good["weights"][3] = bad
    text = json.dumps(good)  # writes the JSON extensions NaN / Infinity, which json.loads accepts
    assert ("NaN" in text) or ("Infinity" in text)
    refused(text, "'weights[3]'", "not a finite number")


@pytest.mark.parametrize("bad", [1.6, -1.6, 1.5000001])
def test_weight_outside_range(good, bad):
    good["weights"][5] = bad
    refused(good, "'weights[5]'", "outside the allowed range")


@pytest.mark.parametrize("edge", [1.5, -1.5])
def test_weight_at_the_range_edge_is_allowed(good, edge):
    good["weights"][5] = edge
    assert parse_controller(json.dumps(good)).weights[5] == edge


@pytest.mark.parametrize("bad", ["0.5", None, True, [0.5], {"w": 1}])
def test_non_number_weight(good, bad):
    good["weights"][2] = bad
    refused(good, "'weights[2]'", "is not a finite number")


def test_weights_not_a_list(good):
    good["weights"] = {"a": 1}
    refused(good, "'weights'", "is not a list of finite numbers")


def test_unknown_schema_version(good):
    good["version"] = 4
    refused(good, "'version'", "4 is not version 2 or 3")


def test_a_version_1_file_is_refused_with_what_to_do(good):
    good["version"] = 1
    refused(good, "'version'", "version 1 file", "joint axes", "learn the controller again")


@pytest.mark.parametrize("axis", [[1, 0], [1, 1, 0], [0, 0, 2], [True, 0, 0], "x"])
def test_a_bad_axis_is_refused(good, axis):
    good["oscillators"][3]["axis"] = axis
    refused(good, "'oscillators[3].axis")


def test_an_edited_axis_no_longer_matches_the_fingerprint(good):
    good["oscillators"][0]["axis"] = [1, 0, 0] if good["oscillators"][0]["axis"] != [1, 0, 0] else [0, 1, 0]
    refused(good, "'body.fingerprint'", "does not match")


def test_wrong_schema_name(good):
    good["schema"] = "robotctl/brain"
    refused(good, "'schema'", "robotctl/brain")


@pytest.mark.parametrize(
    "path",
    [
        ("weights",),
        ("body",),
        ("body", "fingerprint"),
        ("body", "name"),
        ("oscillators",),
        ("couplings",),
        ("direction_deg",),
        ("control_rate_hz",),
        ("output",),
        ("output", "amplitude_rad"),
        ("schema",),
        ("version",),
    ],
)
def test_missing_field(good, path):
    target = good
    for key in path[:-1]:
        target = target[key]
    del target[path[-1]]
    refused(good, f"field '{'.'.join(path)}'", "missing")


def test_fingerprint_not_matching_own_oscillators(good):
    # swap two oscillators' hinge ids: the declared fingerprint no longer describes the file's topology
    osc = good["oscillators"]
    osc[0]["hinge"], osc[1]["hinge"] = osc[1]["hinge"], osc[0]["hinge"]
    refused(good, "'body.fingerprint'", good["body"]["fingerprint"], "does not match")


def test_fingerprint_edited(good):
    good["body"]["fingerprint"] = "sha256:0000000000000000"
    refused(good, "'body.fingerprint'", "does not match")


def test_fingerprint_not_matching_own_couplings(good):
    good["couplings"] = good["couplings"][:-1]
    good["weights"] = good["weights"][:-1]  # keep the weight count consistent with the couplings
    refused(good, "'body.fingerprint'", "does not match")


def test_fingerprint_not_matching_a_moved_cell(good):
    good["oscillators"][4]["cell"][0] += 5
    refused(good, "'body.fingerprint'", "does not match")


@pytest.mark.parametrize("pair", [[0, 8], [0, 99], [-1, 2], [3, 3], [4, 2]])
def test_coupling_index_out_of_range(good, pair):
    good["couplings"][1] = pair
    refused(good, "'couplings[1]'", "must be indices i < j below 8")


@pytest.mark.parametrize("pair", [[0], [0, 1, 2], [0, "1"], [0, 1.0], [True, 2], "0,1"])
def test_coupling_not_a_pair_of_indices(good, pair):
    good["couplings"][0] = pair
    refused(
        good,
        "'couplings[0]",
        "is not a list of 2 integers" if not isinstance(pair, list) or len(pair) != 2 else "is not an integer",
    )


def test_oscillator_output_out_of_order(good):
    good["oscillators"][2]["output"] = 5
    refused(good, "'oscillators[2].output'")


def test_oscillator_cell_not_two_integers(good):
    good["oscillators"][1]["cell"] = [0, 1, 2]
    refused(good, "'oscillators[1].cell'", "is not a list of 2 integers")


def test_invalid_json_names_the_line(controller):
    lines = controller.dumps().splitlines()
    assert lines[4].strip().startswith('"name"')
    lines[4] = lines[4].replace('"name":', '"name"')  # line 5: a missing colon
    message = refused("\n".join(lines), "not valid JSON", "line 5")
    assert "column" in message


def test_truncated_json_names_a_line(controller):
    text = controller.dumps()
    refused(text[: len(text) // 2], "not valid JSON", "line ")


@pytest.mark.parametrize("text", ["[]", "42", '"controller"', "null"])
def test_json_that_is_not_an_object(text):
    refused(text, "is not a table of schema, version, body")


def test_unsupported_output_function(good):
    good["output"]["function"] = "sigmoid"
    refused(good, "'output.function'", "sigmoid")


@pytest.mark.parametrize(
    "field,value,name",
    [
        ("direction_deg", 181.0, "'direction_deg'"),
        ("direction_deg", -180.5, "'direction_deg'"),
        ("control_rate_hz", 0.0, "'control_rate_hz'"),
        ("control_rate_hz", 5000.0, "'control_rate_hz'"),
        ("amplitude_rad", 0.0, "'output.amplitude_rad'"),
        ("amplitude_rad", -0.5, "'output.amplitude_rad'"),
        ("amplitude_rad", 2.0, "'output.amplitude_rad'"),
        ("amplitude_rad", float("nan"), "'output.amplitude_rad'"),
        ("direction_deg", "north", "'direction_deg'"),
        ("control_rate_hz", True, "'control_rate_hz'"),
    ],
)
def test_out_of_range_settings(good, field, value, name):
    if field == "amplitude_rad":
        good["output"]["amplitude_rad"] = value
    else:
        good[field] = value
    refused(json.dumps(good), name)


def test_provenance_must_be_an_object(good):
    good["provenance"] = ["x"]
    refused(good, "'provenance'")


def test_provenance_is_optional(good):
    del good["provenance"]
    assert parse_controller(json.dumps(good)).provenance == {}


def test_constructor_validates_too(spider9):
    with pytest.raises(ControllerError, match=r"'weights\[0\]'"):
        Controller(spider9, [1.6] + [0.0] * 17, direction_deg=0.0, amplitude_rad=1.0)
    with pytest.raises(ControllerError, match="'weights'"):
        Controller(spider9, [0.0] * 13, direction_deg=0.0, amplitude_rad=1.0)


# --- body checks and files ---------------------------------------------------------------------------------------


def test_check_body_accepts_the_same_topology(controller, spider9):
    controller.check_body(topology(load_body("spider9")))
    controller.check_body(spider9)


def test_check_body_refuses_another_body(controller, gecko7):
    with pytest.raises(ControllerError) as info:
        controller.check_body(gecko7, source="up.json")
    message = str(info.value)
    assert "'spider9'" in message and "'gecko7'" in message
    assert controller.fingerprint in message and gecko7.fingerprint in message
    assert "body.fingerprint" in message
    assert "up.json" in message


def test_missing_file(tmp_path):
    path = tmp_path / "nope.json"
    with pytest.raises(ControllerError) as info:
        load_controller(path)
    assert "nope.json" in str(info.value)


def test_controller_error_is_a_value_error():
    assert issubclass(ControllerError, ValueError)


# --- the CPG a controller runs -----------------------------------------------------------------------------------


def test_controller_cpg(controller, spider9):
    cpg = controller.cpg()
    assert isinstance(cpg, Cpg)
    assert cpg.n == 8
    out = cpg.step(1.0 / controller.rate_hz)
    assert out.shape == (8,)
    assert np.all(np.abs(out) <= controller.amplitude_rad)
    assert cpg.amplitude == controller.amplitude_rad
    # it runs exactly the matrix of the file's topology and weights
    ref = Cpg(cpg_matrix(8, spider9.couplings, controller.weights), controller.amplitude_rad)
    ref.step(1.0 / controller.rate_hz)
    np.testing.assert_array_equal(cpg.state, ref.state)


def test_loaded_controller_runs_like_the_original(controller):
    a, b = controller.cpg(), parse_controller(controller.dumps()).cpg()
    for _ in range(100):
        np.testing.assert_array_equal(a.step(0.02), b.step(0.02))


def test_dumps_does_not_share_state(controller):
    d = controller.to_dict()
    d2 = copy.deepcopy(d)
    d["weights"][0] = 99.0
    assert controller.weights[0] == d2["weights"][0]
    assert not math.isclose(controller.weights[0], 99.0)


@pytest.mark.parametrize(
    "where, key, field",
    [
        (lambda d: d, "weigths", "'weigths'"),
        (lambda d: d["body"], "fingerprnt", "'body.fingerprnt'"),
        (lambda d: d["oscillators"][2], "axes", "'oscillators[2].axes'"),
        (lambda d: d["output"], "amplitude", "'output.amplitude'"),
    ],
)
def test_an_unknown_key_is_refused_naming_where_it_is(good, where, key, field):
    where(good)[key] = 1
    message = refused(good, f"unknown field {field}")
    assert "did you mean" in message


def test_provenance_stays_free_form(good):
    good["provenance"] = {"anything": {"a lab": "records"}}
    assert parse_controller(json.dumps(good)).provenance == good["provenance"]
