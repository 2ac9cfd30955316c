"""The docs stay true: every file the code and the docs cite exists, every cited section is a heading of the
file it names, and the architecture page's user-code block runs as written."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CODE_DIRS = ("manipgraph", "factors", "frontends", "estimators", "robots", "sim", "tracking", "scenarios",
             "benchmarks")
# A path under docs/, optionally followed by a quoted section name: docs/estimators.md "Defaults".
CITATION = re.compile(r"(docs/[A-Za-z0-9_./-]*[A-Za-z0-9_])(?:\s+\"([^\"]+)\")?")


def _sources() -> list[Path]:
    files = [p for d in CODE_DIRS for p in (ROOT / d).rglob("*.py")]
    return files + [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]


def _citations() -> list[tuple[str, str, str | None]]:
    found = []
    for path in _sources():
        for match in CITATION.finditer(path.read_text()):
            found.append((str(path.relative_to(ROOT)), match.group(1), match.group(2)))
    return found


def _headings(path: Path) -> set[str]:
    return {line.lstrip("#").strip() for line in path.read_text().splitlines() if line.startswith("#")}


def test_the_code_cites_docs():
    cited = {file for _, file, _ in _citations()}
    assert "docs/architecture.md" in cited and "docs/estimators.md" in cited


def test_every_cited_docs_file_exists():
    missing = [(src, file) for src, file, _ in _citations() if not (ROOT / file).exists()]
    assert not missing, f"citations of files that do not exist: {missing}"


def test_every_cited_section_is_a_heading():
    bad = []
    for src, file, section in _citations():
        if section is None or not file.endswith(".md") or not (ROOT / file).exists():
            continue
        if not any(heading.startswith(section) for heading in _headings(ROOT / file)):
            bad.append((src, file, section))
    assert not bad, f"citations of sections that are no heading of the file: {bad}"


def test_a_missing_section_is_caught(tmp_path):
    """The check above can fail: a section that is no heading is not found among the headings."""
    page = tmp_path / "page.md"
    page.write_text("# Title\n\n## Keys of the graph\n")
    assert any(h.startswith("Keys") for h in _headings(page))
    assert not any(h.startswith("Estimators") for h in _headings(page))
    assert CITATION.search('see docs/page.md "Estimators".').groups() == ("docs/page.md", "Estimators")


def _architecture_block() -> str:
    text = (ROOT / "docs" / "architecture.md").read_text()
    section = text.split("## What a user writes", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"```python\n(.*?)```", section, flags=re.S)
    assert len(blocks) == 1, "the architecture page's user-code section holds one python block"
    return blocks[0]


def test_architecture_user_code_runs():
    namespace: dict = {}
    exec(compile(_architecture_block(), "docs/architecture.md", "exec"), namespace)
    assert namespace["est"].covariance(namespace["X"](0)).shape == (6, 6)
