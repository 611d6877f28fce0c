"""The code in the README runs as printed, and prints what the README says it prints; the links
of the README and docs/ lead somewhere."""

import os
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
NUMBER = re.compile(r"-?\d[\d,]*\.?\d*(?:e[-+]?\d+)?")


def python_blocks(path: Path) -> list[str]:
    return re.findall(r"```python\n(.*?)```", path.read_text(), re.S)


def printed_block(path: Path, index: int) -> str:
    """The plain block that follows the index-th Python block: what it prints."""
    text = path.read_text()
    after = text.split("```python\n")[index + 1].split("```", 1)[1]
    found = re.search(r"^```\n(.*?)^```", after, re.S | re.M)
    assert found, f"README.md: no output block after Python block {index}"
    return found.group(1)


def _numbers(text: str) -> list[float]:
    return [float(n.replace(",", "")) for n in NUMBER.findall(text)]


@pytest.mark.parametrize("index", range(len(python_blocks(ROOT / "README.md"))))
def test_readme_example_runs(index, capsys):
    namespace: dict = {"__name__": "readme"}
    exec(compile(python_blocks(ROOT / "README.md")[index], "README.md", "exec"), namespace)
    result = namespace["result"]
    assert result.mean < result.initial_mean
    assert result.status == "converged"
    printed, expected = capsys.readouterr().out, printed_block(ROOT / "README.md", index)
    # The words must match exactly; the numbers to 1e-6 relative (the last digits of a
    # full-precision float may differ between CPUs that vectorize differently).
    assert NUMBER.sub("#", printed) == NUMBER.sub("#", expected)
    assert _numbers(printed) == pytest.approx(_numbers(expected), rel=1e-6)


DOCUMENTS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
FENCE = re.compile(r"^ {0,3}(```|~~~).*?^ {0,3}\1", re.S | re.M)
CODE_SPAN = re.compile(r"`+[^`\n]*`+")
LINK = re.compile(r"!?\[[^\]\n]*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
REFERENCE = re.compile(r"^ {0,3}\[[^\]\n]+\]:\s*<?(\S+?)>?(?:\s.*)?$", re.M)


def _prose(text: str) -> str:
    """The text without its code blocks and code spans, where a link is only text."""
    return CODE_SPAN.sub("", FENCE.sub("", text))


def _anchors(path: Path) -> set[str]:
    """The anchors GitHub gives the headings of a Markdown file."""
    anchors: set[str] = set()
    for line in FENCE.sub("", path.read_text(encoding="utf-8")).splitlines():
        heading = re.match(r"^ {0,3}#{1,6}\s+(.*?)\s*#*\s*$", line)
        if heading:
            slug = re.sub(r"[^\w\- ]", "", heading.group(1).lower()).replace(" ", "-")
            anchor, repeat = slug, 0
            while anchor in anchors:
                repeat += 1
                anchor = f"{slug}-{repeat}"
            anchors.add(anchor)
    return anchors


def relative_links(path: Path) -> list[str]:
    """The targets of a Markdown file's links that point into the repository."""
    prose = _prose(path.read_text(encoding="utf-8"))
    targets = LINK.findall(prose) + REFERENCE.findall(prose)
    return [t for t in targets if not re.match(r"^[a-z][a-z0-9+.-]*:", t, re.I)]


def test_the_link_checker_sees_what_a_reader_sees(tmp_path):
    page = tmp_path / "page.md"
    page.write_text(
        "# A title\n\n## The `agv` case: results\n\n## The `agv` case: results\n\n"
        "[a](other.md#x) ![b](img.png) [c](https://example.org) `[d](not-a-link.md)`\n\n"
        "```\n[e](not-a-link-either.md)\n```\n\n[f]: <ref.md>\n",
        encoding="utf-8",
    )
    assert relative_links(page) == ["other.md#x", "img.png", "ref.md"]
    assert _anchors(page) == {"a-title", "the-agv-case-results", "the-agv-case-results-1"}


@pytest.mark.parametrize("document", DOCUMENTS, ids=lambda path: path.name)
def test_every_relative_link_points_to_an_existing_file_and_heading(document):
    broken = []
    for target in relative_links(document):
        file, _, anchor = target.partition("#")
        destination = (document.parent / file).resolve() if file else document
        if not destination.exists():
            broken.append(f"{target} (no file {os.path.relpath(destination, ROOT)})")
        elif anchor and destination.suffix == ".md" and anchor not in _anchors(destination):
            broken.append(f"{target} (no heading with the anchor #{anchor})")
    assert not broken, f"{document.relative_to(ROOT)}: broken links: {broken}"


def test_the_readme_stays_short():
    # Issue #14: the README is the entry point (what assay is, set-up, the example, the main
    # result, the commands, pointers); long discussions belong in docs/.
    lines = (ROOT / "README.md").read_text(encoding="utf-8").count("\n")
    assert lines <= 300, f"README.md has {lines} lines; move discussions into docs/ (<= 300)"
