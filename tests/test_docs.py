"""The documentation: README.md is a short map that starts with the two commands, every relative link in it
and in docs/ leads somewhere, and docs/cli.md is what the CLI says now (scripts/cli_reference.py)."""

import importlib.util
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
DOCS = ROOT / "docs"
GENERATOR = ROOT / "scripts" / "cli_reference.py"
MAIN_JOB = (
    "python3 -m venv .venv && .venv/bin/pip install '.[all]' && .venv/bin/robotctl learn spider9 --direction -20 "
    "--learner bo --evaluations 100 && .venv/bin/robotctl report"
)
TESTS = ".venv/bin/python -m pytest"
MAX_README_LINES = 200

FENCE = re.compile(r"^```[^\n]*\n(.*?)^```[ \t]*$", re.MULTILINE | re.DOTALL)
INLINE_CODE = re.compile(r"`[^`\n]*`")
LINK = re.compile(r"(?<!!)\[[^\]\n]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)|!\[[^\]\n]*\]\(([^)\s]+)\)")
HEADING = re.compile(r"^(#{1,6})\s+(.*?)\s*#*\s*$", re.MULTILINE)


def generator():
    spec = importlib.util.spec_from_file_location("cli_reference", GENERATOR)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def markdown_files() -> list[Path]:
    return [README, *sorted(DOCS.glob("*.md"))]


def prose(text: str) -> str:
    """The text without fenced code blocks and inline code, where brackets are not links."""
    return INLINE_CODE.sub("", FENCE.sub("", text))


def anchors(path: Path) -> set[str]:
    """GitHub's anchors for a Markdown file's headings: lower case, punctuation dropped, spaces to hyphens,
    repeats numbered."""
    seen: dict[str, int] = {}
    result = set()
    for _, title in HEADING.findall(FENCE.sub("", path.read_text())):
        title = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", title)  # a link's text
        slug = re.sub(r"[^\w\- ]", "", title.lower()).replace(" ", "-")
        count = seen.get(slug, 0)
        seen[slug] = count + 1
        result.add(slug if count == 0 else f"{slug}-{count}")
    return result


# --- docs/cli.md -------------------------------------------------------------------------------------------


def test_cli_reference_is_up_to_date():
    expected = generator().render()
    path = DOCS / "cli.md"
    current = path.read_text() if path.is_file() else ""
    if current != expected:
        old, new = current.splitlines(), expected.splitlines()
        line = next((i for i, (a, b) in enumerate(zip(old, new)) if a != b), min(len(old), len(new)))
        pytest.fail(
            f"docs/cli.md is stale (first difference at line {line + 1}: "
            f"{(old[line] if line < len(old) else '<end>')!r} vs {(new[line] if line < len(new) else '<end>')!r}); "
            "run `python scripts/cli_reference.py` and commit the result"
        )


def test_cli_reference_covers_every_command_in_a_stable_order():
    text = generator().render()
    headings = [line[3:] for line in text.splitlines() if line.startswith("## robotctl")]
    assert headings[0] == "robotctl"
    for path in (
        "robotctl learn",
        "robotctl calibrate servos",
        "robotctl calibrate camera",
        "robotctl report trials",
        "robotctl sim eval",
    ):
        assert path in headings
    assert len(headings) == len(set(headings))
    assert text == generator().render()  # deterministic
    assert "[default: (the number of cores)]" in text  # not this machine's core count


def test_check_fails_on_a_stale_file(tmp_path, monkeypatch, capsys):
    module = generator()
    stale = tmp_path / "cli.md"
    stale.write_text("# Command-line reference\n")
    monkeypatch.setattr(module, "OUTPUT", stale)
    monkeypatch.setattr(module, "ROOT", tmp_path)
    assert module.main(["--check"]) == 1
    assert "stale" in capsys.readouterr().err and stale.read_text() == "# Command-line reference\n"
    assert module.main([]) == 0
    assert module.main(["--check"]) == 0


def test_the_generator_loads_neither_pybullet_nor_opencv():
    code = (
        "import sys\n"
        "for name in ('pybullet', 'pybullet_data', 'cv2'):\n"
        "    sys.modules[name] = None\n"
        "import runpy\n"
        f"module = runpy.run_path({str(GENERATOR)!r})\n"
        "assert module['render']().startswith('# Command-line reference')\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr


# --- README.md ---------------------------------------------------------------------------------------------


def test_readme_is_short():
    lines = README.read_text().splitlines()
    assert len(lines) <= MAX_README_LINES, (
        f"README.md has {len(lines)} lines; at most {MAX_README_LINES} (move reference material to docs/)"
    )


def test_readme_starts_with_the_two_commands():
    blocks = [block.strip() for block in FENCE.findall(README.read_text())]
    assert blocks[:2] == [MAIN_JOB, TESTS]


def test_readme_names_the_fast_test_tier():
    assert '.venv/bin/python -m pytest -m "not slow"' in README.read_text()


# --- links -------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("path", markdown_files(), ids=lambda p: str(p.relative_to(ROOT)))
def test_relative_links_lead_to_files_that_exist(path):
    broken = []
    for match in LINK.finditer(prose(path.read_text())):
        target = match.group(1) or match.group(2)
        if re.match(r"^[a-z][a-z0-9+.-]*:", target, re.IGNORECASE):  # http:, https:, mailto: ...
            continue
        file_part, _, anchor = target.partition("#")
        destination = (path.parent / file_part).resolve() if file_part else path
        if not destination.exists():
            broken.append(
                f"{target} (no file "
                f"{destination.relative_to(ROOT) if destination.is_relative_to(ROOT) else destination})"
            )
        elif anchor and destination.suffix == ".md" and anchor not in anchors(destination):
            broken.append(f"{target} (no heading #{anchor} in {destination.relative_to(ROOT)})")
    assert not broken, f"{path.relative_to(ROOT)}: broken links: " + "; ".join(broken)


def test_the_docs_the_readme_promises_exist():
    text = README.read_text()
    for name in (
        "conventions",
        "simulator",
        "learning",
        "learning-table",
        "robot",
        "protocol",
        "calibration",
        "trials",
        "file-formats",
        "cli",
    ):
        assert (DOCS / f"{name}.md").is_file()
        assert f"(docs/{name}.md)" in text
