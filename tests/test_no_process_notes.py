"""The repository reads as a product: no notes about how it was made, no file outside it cited.

Every text file git knows (tracked, or new and not ignored) is searched for words of
work-process notes and for citations of a reference file that is not part of the
repository. Results are labelled by date and commit instead; the paper is cited by its
sections, the released Caffe code by its files, featrecon's own choices by docs/differences.md.
Allowed: pytest's ``scope="session"`` and the plural of the second word inside a URL.
"""
from __future__ import annotations

import re
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# spelled in pieces so that this file passes its own search
_WORDS = ["sess" + "ion", "iss" + "ue", "bri" + "ef", "le" + "nt"]
FORBIDDEN = re.compile(r"\b(?:" + "|".join(_WORDS) + r")s?\b|\bthis\s+mach" + r"ine\b|\bREFER" + r"ENCE\.md\b",
                       re.IGNORECASE)
ALLOWED = [
    re.compile(r"""scope\s*=\s*["']""" + _WORDS[0] + """["']"""),  # pytest fixtures
    re.compile(r"https?://\S+"),  # e.g. a project's bug-tracker page
]


def _files() -> list[Path]:
    out = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"], cwd=ROOT,
                         capture_output=True, check=True).stdout.decode()
    return [ROOT / p for p in sorted(set(out.split("\0"))) if p]


def _text(path: Path) -> str | None:
    try:
        data = path.read_bytes()
    except OSError:  # listed by git but deleted in the working tree
        return None
    if b"\0" in data[:8192]:
        return None
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        return None


def line_hits(text: str) -> list[tuple[int, str, str]]:
    """(line number, the word found, the line) of every line with a forbidden word."""
    hits = []
    for i, line in enumerate(text.splitlines(), 1):
        rest = line
        for allowed in ALLOWED:
            rest = allowed.sub(" ", rest)
        m = FORBIDDEN.search(rest)
        if m:
            hits.append((i, m.group(0), line.strip()))
    return hits


def test_no_process_notes_in_the_repository():
    files = _files()
    assert len(files) > 50  # the search ran over the repository
    hits = [f"{path.relative_to(ROOT)}:{i}: {word!r}: {line[:120]}"
            for path in files if (text := _text(path)) is not None for i, word, line in line_hits(text)]
    assert not hits, "process notes or citations of a file outside the repository:\n" + "\n".join(hits)


def test_the_search_finds_what_it_should():
    w = _WORDS
    text = (f"measured in {w[0]} 3\nas the {w[1]} asked\nsee the {w[2]}\nthe machine was {w[3]}\n"
            f"timings on THIS  MACH{'INE'}\nsee REFER{'ENCE'}.md section 2\n"
            f"@pytest.fixture(scope=\"{w[0]}\")\nhttps://github.com/a/b/{w[1]}s/12\n"
            "briefly, excellent, silent, issuer, sessional\n")
    assert [i for i, _, _ in line_hits(text)] == [1, 2, 3, 4, 5, 6]
