"""What `robotctl --help` and each command's help tell a new user, and one convention for what commands share."""

import click
import pytest
from click.testing import CliRunner

from robotctl.host.cli import SECTIONS, cli


def commands(group: click.Group = cli, path: tuple[str, ...] = ()):
    for name, command in group.commands.items():
        if isinstance(command, click.Group):
            yield from commands(command, (*path, name))
        yield (*path, name), command


def test_the_top_level_help_groups_the_commands_as_the_readme_does_and_shows_each_summary_whole():
    text = CliRunner().invoke(cli, ["--help"], terminal_width=200).output
    usage, description, rest = text.split("\n\n", 2)
    for title in SECTIONS:
        assert f"\n{title}:\n" in rest
    assert "..." not in rest
    assert sorted(name for names in SECTIONS.values() for name in names) == sorted(cli.commands)
    assert all(word in description for word in ("robots", "calibration", "virtual lab"))


@pytest.mark.parametrize("path, command", list(commands()), ids=lambda v: " ".join(v) if isinstance(v, tuple) else "")
def test_every_option_says_what_it_is_for(path, command):
    missing = [p.opts[-1] for p in command.params if isinstance(p, click.Option) and not p.help and not p.hidden]
    assert not missing, f"robotctl {' '.join(path)}: options without help: {missing}"


def test_output_folders_and_files_are_all_o_output():
    for path, command in commands():
        for p in command.params:
            assert "--out" not in getattr(p, "opts", ()), f"robotctl {' '.join(path)} has --out, not -o/--output"


@pytest.mark.parametrize("name", ["status", "stop", "upload", "delete", "trial", "calibrate servos"])
def test_the_robot_is_the_first_argument_of_every_command_on_a_robot(name):
    command = cli
    for part in name.split():
        command = command.commands[part]
    first = next(p for p in command.params if isinstance(p, click.Argument))
    assert first.name == "robot"
    assert not any("--robot" in p.opts for p in command.params if isinstance(p, click.Option))


@pytest.mark.parametrize(
    "args",
    [
        ["trial", "--direction", "0", "--duration", "0"],
        ["score", "{video}", "--direction", "0", "--duration", "-1"],
        ["sim", "eval", "spider9", "{controller}", "--duration", "0"],
        ["learn", "spider9", "--direction", "0", "--learner", "bo", "--duration", "0"],
    ],
)
def test_a_bad_duration_is_worded_the_same_by_every_command(tmp_path, args):
    video, controller = tmp_path / "v.mp4", tmp_path / "c.json"
    video.write_bytes(b"")
    controller.write_text("{}")
    result = CliRunner().invoke(cli, [a.format(video=video, controller=controller) for a in args])
    assert result.exit_code == 2
    assert "is not a positive number of seconds" in result.output, result.output


def test_score_names_a_missing_video_before_anything_else(tmp_path):
    result = CliRunner().invoke(cli, ["score", str(tmp_path / "nothere.mp4"), "--direction", "0"])
    assert result.exit_code == 2 and "nothere.mp4" in result.output and "does not exist" in result.output
    assert "arena.toml" not in result.output
