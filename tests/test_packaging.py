"""What the robot installs, and what the CLI loads before it needs it."""

import subprocess
import sys

BLOCK_LAB_PACKAGES = (
    "import sys\nfor name in ('pybullet', 'scipy', 'click', 'cv2', 'matplotlib', 'PIL'):\n"
    "    sys.modules[name] = None\n"
)


def run_python(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)


def test_the_robot_side_needs_no_lab_packages():
    """The firmware's CPG and controller file, and the body model they check against, import with the
    simulator's and the CLI's dependencies absent (as on the Pi)."""
    result = run_python(
        BLOCK_LAB_PACKAGES
        + "import robotctl.core.cpg, robotctl.core.controller, robotctl.core.body, robotctl.core.topology\n"
        + "import robotctl.core.modules\n"
        + "from robotctl.core.body import load_body\nfrom robotctl.core.topology import topology\n"
        + "print(topology(load_body('spider9')).n_weights)\n"
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "18"


def test_blocking_works_so_the_test_above_means_something():
    result = run_python(BLOCK_LAB_PACKAGES + "import robotctl.sim.simulator\n")
    assert result.returncode != 0 and "ModuleNotFoundError" in result.stderr


def test_cli_help_does_not_load_the_simulator_or_opencv():
    result = run_python(
        "import sys\nfrom click.testing import CliRunner\nfrom robotctl.host.cli import cli\n"
        "assert CliRunner().invoke(cli, ['--help']).exit_code == 0\n"
        "print(sorted(m for m in ('pybullet', 'cv2', 'scipy', 'matplotlib') if m in sys.modules))\n"
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "[]"


def test_everything_lives_under_one_namespace(tmp_path):
    """No generic top-level module (sim, host, ...) is installed: only robotctl.*."""
    result = subprocess.run(
        [
            sys.executable,
            "-c",
            "import importlib.util, robotctl.sim, robotctl.host.cli\n"
            "print([n for n in ('sim', 'host', 'firmware', 'calibration') if importlib.util.find_spec(n)])",
        ],
        capture_output=True,
        text=True,
        cwd=tmp_path,
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "[]"


def test_every_source_package_is_in_the_distribution():
    """pyproject.toml lists the packages explicitly (the folders map onto robotctl.*): a new folder that is
    not listed would import in a development install but be missing from a wheel."""
    import tomllib
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    config = tomllib.loads((root / "pyproject.toml").read_text())["tool"]["setuptools"]
    listed = set(config["packages"])
    folders = {name: root / path for name, path in config["package-dir"].items()}
    found = set()
    for name, folder in folders.items():
        for directory in [folder, *folder.rglob("*")]:
            if directory.is_dir() and "__pycache__" not in directory.parts and any(directory.iterdir()):
                found.add(".".join([name, *directory.relative_to(folder).parts]))
    assert found == listed
