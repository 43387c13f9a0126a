"""The documentation holds together (issue 15, items 2 and 7): every relative link of README.md, README_fmi.md and
docs/*.md names a file inside the repository, nothing points outside it, README stays a five-minute read that
links every page of docs/, and it names the paper's notes."""
from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", ROOT / "README_fmi.md", *sorted((ROOT / "docs").glob("*.md"))]
LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_relative_links_resolve_inside_the_repository(page):
    text = page.read_text(encoding="utf-8")
    for target in LINK.findall(text):
        if re.match(r"[a-z]+://", target) or target.startswith("#") or target.startswith("mailto:"):
            continue
        path = (page.parent / target.split("#")[0]).resolve()
        assert path.exists(), f"{page.name}: broken link {target}"
        assert ROOT in path.parents or path == ROOT, f"{page.name}: {target} points outside the repository"
    assert "../shared" not in text and "/work/" not in text, f"{page.name} names a path outside the repository"


def test_readme_is_short_and_links_every_docs_page():
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    assert len(text.splitlines()) <= 120
    linked = set(LINK.findall(text))
    for page in (ROOT / "docs").glob("*.md"):
        assert f"docs/{page.name}" in linked, f"README does not link docs/{page.name}"
    assert "docs/paper_notes.md" in linked and "## Where to go next" in text
    # the test commands, the whole suite and -m 'not slow', each with how long it takes (issue 25, item 9)
    commands = [line for line in text.splitlines() if line.startswith("python -m pytest")]
    assert any("-m 'not slow'" in c for c in commands) and any("not slow" not in c for c in commands), commands
    assert all(re.search(r"# .*\b\d+ minutes\b", c) for c in commands), commands


def _help(command: str) -> str:
    import contextlib
    import io

    from orchestrator.cli import main
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main([command, "--help"]) == 0
    return " ".join(buf.getvalue().split())          # argparse wraps lines


def test_file_lists_are_what_the_code_writes():
    """README's list of what `walk` writes, docs/orchestrator.md's file table, `run --help` and `plot --help` name
    exactly the files of orchestrator.api.RESULT_FILES (the pictures: orchestrator.plots.PLOT_FILES, which
    tests/test_plots.py holds equal to what make_plots writes)."""
    from orchestrator.api import RESULT_FILES
    from orchestrator.plots import PLOT_FILES
    names = re.compile(r"`([\w.]+\.(?:csv|json|png|gif))`")
    table = (ROOT / "docs" / "orchestrator.md").read_text(encoding="utf-8").split("| file | content |")[1]
    table = table.split("\n\n")[0]
    rows = [names.match(line[2:]).group(1) for line in table.splitlines() if line.startswith("| `")]
    assert sorted(rows) == sorted(RESULT_FILES) and len(rows) == len(RESULT_FILES)
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    walk = readme.split("and writes `results/`:")[1].split("\n\n")[0]
    assert sorted(set(names.findall(walk))) == sorted(RESULT_FILES)
    file_name = re.compile(r"\b[\w]+\.(?:csv|json|png|gif)\b")
    run_help = _help("run").split("Writes into --out:")[1].split("positional arguments")[0]
    assert sorted(set(file_name.findall(run_help))) == sorted(RESULT_FILES)
    plot_help = _help("plot").split("positional arguments")[0]
    assert sorted(set(file_name.findall(plot_help)) - {"summary.json"}) == sorted(PLOT_FILES)
