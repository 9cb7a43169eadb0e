"""The documents a newcomer reads: the front page stays a front page, and every relative link and
image in README.md, results/README.md and docs/ points at a file of the repository."""
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)\)")


def documents() -> list[Path]:
    return [ROOT / "README.md", ROOT / "results" / "README.md", ROOT / "results" / "PROVENANCE.md",
            *sorted((ROOT / "docs").glob("*.md")), ROOT / "envs" / "README.md"]


def test_the_front_page_is_at_most_300_lines_and_answers_the_paper_question_first():
    lines = (ROOT / "README.md").read_text().splitlines()
    assert len(lines) <= 300
    first_screen = "\n".join(lines[:40])
    assert "## Does it reproduce the paper?" in first_screen and "<!-- tables.py headline -->" in first_screen


def test_every_relative_link_resolves():
    broken = []
    for doc in documents():
        if not doc.exists():
            continue
        for target in LINK.findall(doc.read_text()):
            if re.match(r"[a-z]+:", target) or target.startswith("#"):
                continue  # a web address or an anchor on the same page
            path = (doc.parent / target.split("#")[0]).resolve()
            if not path.exists():
                broken.append(f"{doc.relative_to(ROOT)}: {target}")
    assert not broken, "links to files that do not exist: " + ", ".join(broken)


def test_the_pages_the_front_page_links_to_exist():
    readme = (ROOT / "README.md").read_text()
    for page in ("results/README.md", "docs/protocol.md", "docs/formats.md", "docs/teaching.md",
                 "docs/devices.md", "docs/troubleshooting.md", "docs/llm-teacher.md"):
        assert f"({page})" in readme and (ROOT / page).is_file(), page
