"""The documentation stands alone and stays usable: the README is a short guide, every relative
link in it and in docs/ leads somewhere, the two fresh-machine commands are the ones CI runs,
and nothing refers to files outside the repository."""

from __future__ import annotations

import re
import shutil
import subprocess
import unicodedata
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
DOCS = sorted((ROOT / "docs").glob("*.md"))

README_MAX_BYTES = 16000
# Names of files that lived beside the repository while it was built; a clone has none of them.
# Spelt in pieces so that this file does not match itself.
OUTSIDE = [re.escape(s) for s in ("../" + "shared", "shared/" + "paper", "DESIGN" + ".md", "FACTS" + ".md")]
OUTSIDE_RE = re.compile("|".join(OUTSIDE + [r"\bDESIGN's"]))

# [text](target) and ![alt](target); the target ends at whitespace or ')'.
LINK_RE = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")
FENCE_RE = re.compile(r"^```.*?^```", re.S | re.M)
HEADING_RE = re.compile(r"^(#{1,6})\s+(.+?)\s*#*\s*$", re.M)


def tracked_text_files() -> list[Path]:
    """The repository's files as git lists them, or, without git, every file outside ignored or
    hidden folders; binary files (a NUL byte in the first 8 kB) are skipped."""
    files: list[Path] = []
    if shutil.which("git") and (ROOT / ".git").exists():
        out = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, timeout=60)
        if out.returncode == 0:
            files = [ROOT / name for name in out.stdout.decode().split("\0") if name]
    if not files:
        skip = {".venv", "__pycache__", "out", "build", "data", "runs", "eval", "ablation"}
        files = [p for p in ROOT.rglob("*") if p.is_file()
                 and not any(part in skip or (part.startswith(".") and part != ".ci")
                             for part in p.relative_to(ROOT).parts[:-1])]
    text = []
    for p in files:
        if p.is_file() and b"\0" not in p.read_bytes()[:8192]:
            text.append(p)
    return text


def github_slug(heading: str) -> str:
    """The anchor GitHub gives a heading: markup dropped, lower case, punctuation removed
    (letters, digits, '_', '-' and spaces kept), spaces to '-'."""
    text = re.sub(r"!?\[([^\]]*)\]\([^)]*\)", r"\1", heading)     # a link's text stays
    text = text.replace("`", "").strip().lower()
    kept = "".join(c for c in text if c in " -_" or unicodedata.category(c)[0] in "LN")
    return kept.replace(" ", "-")


def anchors(path: Path) -> set[str]:
    text = FENCE_RE.sub("", path.read_text(encoding="utf-8"))
    seen: dict[str, int] = {}
    out = set()
    for _, title in HEADING_RE.findall(text):
        slug = github_slug(title)
        n = seen.get(slug, 0)
        seen[slug] = n + 1
        out.add(slug if n == 0 else f"{slug}-{n}")
    return out


def relative_links(path: Path) -> list[str]:
    text = FENCE_RE.sub("", path.read_text(encoding="utf-8"))
    text = re.sub(r"`[^`\n]*`", "", text)            # code spans are not links
    return [t for t in LINK_RE.findall(text) if not re.match(r"[a-z][a-z0-9+.-]*:", t)]


def test_github_slug_matches_githubs_rule():
    assert github_slug("Evaluation and the paper's ablation") == "evaluation-and-the-papers-ablation"
    assert github_slug("The `medium` preset") == "the-medium-preset"
    assert github_slug("SimCol3D `cam.txt`") == "simcol3d-camtxt"
    assert github_slug("Layers and the import rule") == "layers-and-the-import-rule"


def test_readme_is_a_short_guide():
    size = README.stat().st_size
    assert size < README_MAX_BYTES, f"README.md is {size} bytes; move detail into docs/ (limit {README_MAX_BYTES})"


@pytest.mark.parametrize("doc", [README, *DOCS], ids=lambda p: p.relative_to(ROOT).as_posix())
def test_every_relative_link_leads_to_a_file_and_heading(doc):
    broken = []
    for target in relative_links(doc):
        file_part, _, anchor = target.partition("#")
        dest = (doc.parent / file_part).resolve() if file_part else doc
        if not dest.exists():
            broken.append(f"{target}: no file {dest.relative_to(ROOT) if dest.is_relative_to(ROOT) else dest}")
        elif anchor and dest.suffix == ".md" and anchor not in anchors(dest):
            broken.append(f"{target}: no heading #{anchor} in {dest.name}")
        elif not dest.resolve().is_relative_to(ROOT):
            broken.append(f"{target}: outside the repository")
    assert not broken, f"{doc.name}: " + "; ".join(broken)


def test_link_check_can_fail(tmp_path):
    doc = tmp_path / "x.md"
    doc.write_text("# Title\n\n[ok](#title) [gone](missing.md) [code](`not a link`)\n```\n[fenced](no.md)\n```\n")
    assert relative_links(doc) == ["#title", "missing.md"]
    assert anchors(doc) == {"title"}


def test_nothing_refers_outside_the_repository():
    hits = []
    for p in tracked_text_files():
        for lineno, line in enumerate(p.read_text(encoding="utf-8", errors="replace").splitlines(), 1):
            if OUTSIDE_RE.search(line):
                hits.append(f"{p.relative_to(ROOT)}:{lineno}: {line.strip()[:80]}")
    assert not hits, "references to files outside the repository:\n" + "\n".join(hits)


def test_outside_pattern_catches_each_spelling():
    for line in ("see ../" "shared/", "as FACTS" ".md says", "DESIGN" ".md", "DESIGN" "'s formula",
                 "the paper in shared/" "paper/"):
        assert OUTSIDE_RE.search(line), line
    assert not OUTSIDE_RE.search("docs/design.md, by design")


def test_readme_commands_are_the_ones_make_and_ci_run():
    first_block = re.search(r"```bash\n(.*?)```", README.read_text(encoding="utf-8"), re.S).group(1)
    commands = [line.split("#")[0].strip() for line in first_block.splitlines() if line.strip()]
    assert commands == ["make render", "make test"]
    ci = [line.strip() for line in (ROOT / ".ci" / "run").read_text().splitlines()
          if line.strip() and not line.lstrip().startswith("#")]
    assert ci[-1] == "make test", f".ci/run ends with {ci[-1]!r}, the README says make test"
    makefile = (ROOT / "Makefile").read_text()
    for target in ("render", "test"):
        assert re.search(rf"^{target}:", makefile, re.M), f"Makefile has no {target} target"


def test_docs_named_in_tracked_files_exist():
    """A comment or help text that sends the reader to docs/X must find docs/X."""
    named = re.compile(r"\bdocs/[\w.-]+\.(?:md|png)")
    missing = set()
    for p in tracked_text_files():
        for name in named.findall(p.read_text(encoding="utf-8", errors="replace")):
            if not (ROOT / name).is_file():
                missing.add(f"{p.relative_to(ROOT)}: {name}")
    assert not missing, "\n".join(sorted(missing))
