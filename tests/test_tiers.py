"""The slow tier's measurement covers the suite: every test has a recorded duration (a new one is measured with
`pytest --store-durations TEST`), and every recorded duration names a test that exists."""

import ast
import json
from pathlib import Path

TESTS = Path(__file__).resolve().parent


def defined() -> set[str]:
    """`tests/FILE.py::NAME` of every test function the suite defines."""
    return {
        f"tests/{path.name}::{node.name}"
        for path in TESTS.glob("test_*.py")
        for node in ast.walk(ast.parse(path.read_text()))
        if isinstance(node, ast.FunctionDef) and node.name.startswith("test_")
    }


def test_every_test_is_measured_and_every_measurement_is_a_test():
    measured = {nodeid.split("[")[0] for nodeid in json.loads((TESTS / "durations.json").read_text())}
    tests = defined()
    assert sorted(tests - measured) == [], "not measured: run `pytest --store-durations` on them"
    assert sorted(measured - tests) == [], "measured, but no such test: remove them from tests/durations.json"
