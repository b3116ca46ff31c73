"""The README is a landing page (issue 25): at most 200 lines, its two commands as CI runs them,
and every file it links to exists. The rest of the text lives in docs/ and benchmarks/README.md."""

from __future__ import annotations

import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
README = REPO / "README.md"

#: The README's two commands, verbatim: the first is what a new user runs, the second what CI runs.
DEMO = (
    "python -m venv .venv && . .venv/bin/activate && python -m pip install . && "
    "fulcrum-analysis demo -o fulcrum-demo"
)
TESTS = (
    'python -m venv .venv && . .venv/bin/activate && python -m pip install -e ".[test]" && '
    "python -m pytest"
)


def test_the_readme_has_at_most_200_lines() -> None:
    n = len(README.read_text(encoding="utf-8").splitlines())
    assert n <= 200, f"README.md has {n} lines: move the detail into docs/ (issue 25)"


def test_the_readme_gives_the_two_commands_and_ci_runs_the_second() -> None:
    text = README.read_text(encoding="utf-8")
    blocks = re.findall(r"```bash\n(.*?)```", text, flags=re.DOTALL)
    commands = [line for b in blocks for line in b.splitlines() if not line.startswith("#")]
    assert commands[:2] == [DEMO, TESTS]
    assert (REPO / ".ci" / "run").read_text().rstrip().splitlines()[-1] == TESTS


def test_every_file_the_readme_links_to_exists() -> None:
    text = README.read_text(encoding="utf-8")
    targets = [t for t in re.findall(r"\]\(([^)\s]+)\)", text) if "://" not in t]
    assert targets, "the README links to nothing"
    assert [t for t in targets if not (REPO / t.split("#")[0]).exists()] == []
