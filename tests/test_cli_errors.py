"""The command line's error policy: the toolkit's own errors and file errors print one line (exit 1);
anything else is a bug and keeps its traceback."""

import errno

import click
import pytest
from click.testing import CliRunner

from robotctl.core.errors import RobotctlError, SimulationError
from robotctl.host.cli import _Group, cli


def group_raising(exc: BaseException) -> click.Group:
    @click.group(cls=_Group)
    def top() -> None:
        pass

    @top.command()
    def go() -> None:
        raise exc

    return top


@pytest.mark.parametrize(
    "exc, line",
    [
        (
            SimulationError("part of the robot is 0.031 m below the floor at t = 12.340 s"),
            "Error: part of the robot is 0.031 m below the floor at t = 12.340 s",
        ),
        (
            FileNotFoundError(errno.ENOENT, "No such file or directory", "/tmp/x/best.json"),
            "Error: /tmp/x/best.json: No such file or directory",
        ),
        (
            PermissionError(errno.EACCES, "Permission denied", "/etc/robots.toml"),
            "Error: /etc/robots.toml: Permission denied",
        ),
    ],
)
def test_user_errors_are_one_line_and_exit_1(exc, line):
    result = CliRunner().invoke(group_raising(exc), ["go"])
    assert result.exit_code == 1
    assert result.output == line + "\n"
    assert "Traceback" not in result.output


@pytest.mark.parametrize("exc", [ValueError("a bug"), KeyError("hinge"), OSError("no filename")])
def test_a_programming_error_keeps_its_traceback(exc):
    result = CliRunner().invoke(group_raising(exc), ["go"])
    assert result.exit_code == 1 and result.exception is exc  # not turned into a message: click's runner holds it
    assert not isinstance(exc, RobotctlError)


def test_a_misspelled_body_key_is_one_line_naming_file_module_and_key(tmp_path):
    from robotctl.core.body import suite_path

    path = tmp_path / "spider9-typo.yaml"
    path.write_text(suite_path("spider9").read_text().replace("orientation : -90", "orientaton : -90", 1))
    result = CliRunner().invoke(cli, ["inspect", str(path)])
    assert result.exit_code == 1, result.output
    assert result.output.count("\n") == 1 and "Traceback" not in result.output
    assert str(path) in result.output and "module 'Leg00'" in result.output
    assert "unknown key 'orientaton' (did you mean 'orientation'?)" in result.output
