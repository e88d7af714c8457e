"""The tests do not depend on the folder they are started from, and what a user's commands leave in a checkout
is not taken for part of it."""

import shutil
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent


def test_a_test_runs_in_an_empty_folder_outside_the_checkout():
    here = Path.cwd().resolve()
    assert list(here.iterdir()) == [] and not here.is_relative_to(REPO)


@pytest.mark.skipif(shutil.which("git") is None or not (REPO / ".git").exists(), reason="not a git checkout")
@pytest.mark.parametrize(
    "left",
    [
        "best.json",
        "best_+40.json",
        "best_-20.json",
        "results.sqlite",
        "results.sqlite-wal",
        "report/fitness.png",
        "lab/lab.json",
        "trials/trials.sqlite",
        "trials/20261223-101500-spider9-a/track.csv",
        "spider9.mp4",
        "camera.toml",
        "markers/board.pdf",
    ],
)
def test_what_the_commands_leave_in_a_checkout_is_ignored(left):
    """The README's main command and its "try it without a robot" steps, run in the checkout."""
    result = subprocess.run(["git", "-C", str(REPO), "check-ignore", "--no-index", "-q", left])
    assert result.returncode == 0, f"{left} is not in .gitignore"
