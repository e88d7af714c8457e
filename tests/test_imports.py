"""The import rule, read from every module's imports (relative ones resolved): core at the bottom, firmware,
sim and calibration on core only, host on top (core <- firmware | sim | calibration <- host); and robotd in an
interpreter without the lab's packages."""

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PARTS = ("core", "sim", "firmware", "calibration", "host")
# Third-party packages each part may import (the standard library is always allowed).
THIRD_PARTY = {
    "core": {"numpy", "yaml"},
    "firmware": {"numpy", "yaml", "serial", "gpiozero", "adafruit_pca9685", "adafruit_extended_bus"},
    "sim": None,  # the lab's packages: anything installed
    "calibration": {"numpy", "yaml", "cv2", "tomli_w", "matplotlib"},  # OpenCV, and the sheets' PDF
    "host": None,
}
ROBOTCTL = {  # which parts of robotctl each part may import
    "core": {"core"},
    "firmware": {"core", "firmware"},
    "sim": {"core", "sim"},
    "calibration": {"core", "calibration"},
    "host": {"core", "sim", "calibration", "host"},
}


def module_name(path: Path, root: Path = ROOT) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(["robotctl", *parts])


def imports(path: Path, root: Path = ROOT) -> list[tuple[str, int]]:
    """Every module `path` imports (at any depth of the file), absolute, with its line."""
    name = module_name(path, root)
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found += [(alias.name, node.lineno) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module
            found.append((target, node.lineno))
            if node.module is None or node.level:  # `from . import x` imports the submodule x
                found += [(f"{target}.{alias.name}", node.lineno) for alias in node.names]
    return found


def sources(part: str, root: Path = ROOT) -> list[Path]:
    return sorted((root / part).rglob("*.py"))


def violations(part: str, root: Path = ROOT) -> list[str]:
    bad = []
    for path in sources(part, root):
        for target, line in imports(path, root):
            top = target.split(".")[0]
            where = f"{path.relative_to(root)}:{line} imports {target}"
            if top == "robotctl":
                other = target.split(".")[1] if "." in target else ""
                if other in PARTS and other not in ROBOTCTL[part]:
                    bad.append(where)
            elif top not in sys.stdlib_module_names and top != "__future__":
                allowed = THIRD_PARTY[part]
                if allowed is not None and top not in allowed:
                    bad.append(where)
    return bad


@pytest.mark.parametrize("part", PARTS)
def test_each_part_imports_only_what_the_rule_allows(part):
    assert sources(part), f"no modules found in {part}/"
    assert violations(part) == []


def test_the_checker_catches_what_the_rule_forbids(tmp_path):
    """A firmware module reaching into sim by a relative import inside a function, and one importing scipy."""
    (tmp_path / "firmware" / "servos").mkdir(parents=True)
    (tmp_path / "firmware" / "servos" / "bad.py").write_text("def f():\n    from ...sim import simulator\n")
    (tmp_path / "firmware" / "worse.py").write_text("import numpy\nfrom scipy import linalg\nfrom ..core import cpg\n")
    assert violations("firmware", tmp_path) == [
        "firmware/servos/bad.py:2 imports robotctl.sim",
        "firmware/servos/bad.py:2 imports robotctl.sim.simulator",
        "firmware/worse.py:2 imports scipy",
    ]


def test_the_checker_sees_relative_and_late_imports(tmp_path):
    (tmp_path / "firmware" / "servos").mkdir(parents=True)
    path = tmp_path / "firmware" / "servos" / "gpio.py"
    path.write_text(
        "from .base import ServoBank\nfrom ...core import errors\n\n\ndef f():\n    import robotctl.sim.simulator\n"
    )
    found = [target for target, _ in imports(path, tmp_path)]
    assert {"robotctl.firmware.servos.base", "robotctl.core.errors", "robotctl.sim.simulator"} <= set(found)
    assert violations("firmware", tmp_path) == ["firmware/servos/gpio.py:6 imports robotctl.sim.simulator"]


BLOCKED = ("pybullet", "scipy", "cv2", "click", "matplotlib", "PIL")


def test_robotd_runs_without_the_lab_packages(tmp_path):
    """robotd, its servo backends and the controller check import and answer `hello` in a fresh interpreter
    where pybullet, scipy, OpenCV, click and matplotlib cannot be imported, as on the robot's Pi."""
    config = (ROOT / "examples" / "robotd-spider9.toml").read_text().replace('type = "pca9685"', 'type = "fake"')
    config = config.replace('state_dir = "/var/lib/robotd"', f'state_dir = "{tmp_path}"').replace(
        "[status]", '[status]\npin_factory = "mock"', 1
    )
    (tmp_path / "robotd.toml").write_text(config)
    code = (
        f"import sys\nfor name in {BLOCKED!r}:\n    sys.modules[name] = None\n"
        "import robotctl.firmware.daemon, robotctl.firmware.servos.pca9685, robotctl.firmware.servos.gpio\n"
        "from robotctl.firmware.config import load_config\nfrom robotctl.firmware.robot import Robot\n"
        f"robot = Robot(load_config({str(tmp_path / 'robotd.toml')!r}))\n"
        "reply = robot.handle({'id': 1, 'cmd': 'hello'})\nrobot.shutdown()\n"
        "print(reply['ok'], reply['body'], sorted(m for m in "
        + repr(BLOCKED)
        + " if sys.modules.get(m) is not None))\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "True spider9 []"


def test_the_blocking_means_something():
    result = subprocess.run(
        [
            sys.executable,
            "-c",
            f"import sys\nfor name in {BLOCKED!r}:\n    sys.modules[name] = None\nimport robotctl.sim.simulator\n",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode != 0 and "ModuleNotFoundError" in result.stderr
