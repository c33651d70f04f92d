"""The docs stand alone (issue 21, section 6): every relative link in README.md and
docs/*.md resolves to a file of the project and, with a ``#fragment``, to a heading of that
file (GitHub's anchors: the heading text lower-cased, punctuation dropped, spaces as
hyphens, repeats numbered -1, -2, ...); every test a doc cites as ``tests/FILE.py::NAME``
exists; and what docs/scenarios.md says of the built-in scenarios counts them right."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from thrusttrack.scenarios import builtin_names

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
FENCE = re.compile(r"^(```|~~~).*?^\1[ \t]*$", re.S | re.M)
INLINE_CODE = re.compile(r"`[^`\n]*`")
LINK = re.compile(r"!?\[(?:[^\]\n]|\][^(\n])*?\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
HEADING = re.compile(r"^(#{1,6})[ \t]+(.+?)[ \t#]*$", re.M)


def _prose(text: str) -> str:
    """The text without fenced code blocks (their '#' lines are comments, their brackets code)."""
    return FENCE.sub(lambda m: "\n" * m.group(0).count("\n"), text)


def slug(heading: str) -> str:
    """GitHub's anchor of a heading's text (github-slugger): markdown links to their text,
    lower case, every character that is not a letter, digit, '_', '-' or space dropped,
    spaces to hyphens."""
    s = re.sub(r"!?\[([^\]]*)\]\([^)]*\)", r"\1", heading)
    s = s.lower()
    s = "".join(ch for ch in s if ch.isalnum() or ch in "_- ")
    return s.replace(" ", "-")


def anchors(path: Path) -> set[str]:
    seen: dict[str, int] = {}
    out = set()
    for m in HEADING.finditer(_prose(path.read_text(encoding="utf-8"))):
        base = slug(m.group(2))
        n = seen.get(base, 0)
        out.add(base if n == 0 else f"{base}-{n}")
        seen[base] = n + 1
    return out


def links(path: Path):
    """(line number, target) of every link in the prose of ``path`` (not in code)."""
    text = _prose(path.read_text(encoding="utf-8"))
    for lineno, line in enumerate(text.splitlines(), 1):
        for m in LINK.finditer(INLINE_CODE.sub("", line)):
            yield lineno, m.group(1)


def test_slugs_are_githubs():
    assert slug("5.5 Where the law is valid") == "55-where-the-law-is-valid"
    assert slug("Disturbance estimation (beyond the paper)") == "disturbance-estimation-beyond-the-paper"
    assert slug("`[controller]` (required) — the law and its gains") == "controller-required--the-law-and-its-gains"
    assert slug("Measured: steady error under a constant unknown force, against ε and bandwidth") == \
        "measured-steady-error-under-a-constant-unknown-force-against-ε-and-bandwidth"
    assert slug("4. Level 2: the desired force acceleration $b_d$") == "4-level-2-the-desired-force-acceleration-b_d"


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_relative_link_resolves(doc):
    bad = []
    for lineno, target in links(doc):
        if re.match(r"^[a-z][a-z0-9+.-]*:", target):   # http:, https:, mailto: ... (not checked offline)
            continue
        path, _, fragment = target.partition("#")
        dest = (doc.parent / path).resolve() if path else doc
        where = f"{doc.relative_to(ROOT)}:{lineno}: {target}"
        if not dest.exists():
            bad.append(f"{where}: no file {path}")
        elif not dest.is_relative_to(ROOT):
            bad.append(f"{where}: outside the project")
        elif fragment and dest.suffix == ".md" and fragment not in anchors(dest):
            bad.append(f"{where}: no heading #{fragment} in {dest.relative_to(ROOT)}")
    assert not bad, "\n".join(bad)


def test_the_link_check_can_fail(tmp_path):
    (tmp_path / "a.md").write_text("# Top\n\n[b](b.md) [here](#top) [gone](#nowhere)\n```\n[c](c.md)\n```\n")
    (tmp_path / "b.md").write_text("# B\n")
    found = list(links(tmp_path / "a.md"))
    assert found == [(3, "b.md"), (3, "#top"), (3, "#nowhere")]   # not the link inside the code block
    assert anchors(tmp_path / "a.md") == {"top"}


def test_every_document_a_doc_names_is_in_the_project():
    """A doc that names a document in code (`ERRATA.md`, as issue 21 found, or the paper's
    text) sends the reader to it: it must be a file of the project (beside the doc, at the
    root, or in docs/)."""
    bad = []
    for doc in DOCS:
        for lineno, line in enumerate(_prose(doc.read_text(encoding="utf-8")).splitlines(), 1):
            for m in re.finditer(r"`([\w./-]+\.(?:md|txt))`", line):
                name = m.group(1)
                if not any(p.exists() for p in (doc.parent / name, ROOT / name, ROOT / "docs" / name)):
                    bad.append(f"{doc.relative_to(ROOT)}:{lineno}: {name}")
    assert not bad, bad


def test_every_cited_test_exists():
    cited = set()
    for doc in DOCS:
        cited |= set(re.findall(r"tests/(\w+\.py)::(\w+)", doc.read_text(encoding="utf-8")))
    assert len(cited) >= 20   # docs/errata.md alone cites more
    missing = [f"tests/{f}::{name}" for f, name in sorted(cited)
               if not (ROOT / "tests" / f).exists()
               or not re.search(rf"^def {name}\(", (ROOT / "tests" / f).read_text(encoding="utf-8"), re.M)]
    assert not missing, missing


def test_scenarios_md_counts_the_builtins():
    text = (ROOT / "docs" / "scenarios.md").read_text(encoding="utf-8")
    words = {3: "Three", 4: "Four", 5: "Five", 6: "Six", 7: "Seven", 8: "Eight", 9: "Nine", 10: "Ten"}
    names = builtin_names()
    m = re.search(r"\b(\w+) scenarios ship with the package", text)
    assert m is not None and m.group(1) == words[len(names)], (m and m.group(1), len(names))
    assert all(f"`{n}`" in text for n in names)
