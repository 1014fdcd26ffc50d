"""The repository stands alone: a clone has everything its files point to.

- No tracked file points outside the repository into the shared folder beside it
  (the method and the interfaces live in docs/METHOD.md and docs/INTERFACES.md).
- Every relative link in README.md and docs/*.md names a file that exists in the
  repository.

The first test asks git for the tracked files (one quick ``git ls-files``, no
waiting); it is skipped where the tree is not a git work tree.
"""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
#: Built from two parts so that this file does not contain what it looks for.
OUTSIDE = (".." + "/shared").encode()
#: The same place reached through a path object: the repository's parent joined with it.
OUTSIDE_JOINED = re.compile(rb"parents?(\[\d\])?\s*/\s*[\"']" + b"shared" + rb"[\"'/]")
#: ``[text](target)`` and ``[text](target "title")``; images too (``![alt](...)``).
LINK = re.compile(r"\[[^\]]*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
SCHEME = re.compile(r"^[a-zA-Z][a-zA-Z0-9+.-]*:")


def tracked_files() -> list[Path]:
    git = shutil.which("git")
    if git is None or not (REPO / ".git").exists():
        pytest.skip("not a git work tree")
    out = subprocess.run(
        [git, "ls-files", "-z"], cwd=REPO, capture_output=True, check=True, timeout=30
    ).stdout
    return [REPO / p for p in out.decode().split("\0") if p]


def broken_links(markdown: Path, root: Path) -> list[str]:
    """Relative link targets in ``markdown`` that name no file or folder under ``root``."""
    broken = []
    for target in LINK.findall(markdown.read_text(encoding="utf-8")):
        if target.startswith("#") or SCHEME.match(target):
            continue  # an anchor in the same page, or a URL
        path = target.split("#", 1)[0]
        resolved = (markdown.parent / path).resolve()
        if not resolved.is_relative_to(root.resolve()) or not resolved.exists():
            broken.append(target)
    return broken


def test_no_tracked_file_points_into_the_shared_folder_beside_the_repo() -> None:
    files = tracked_files()
    assert len(files) > 50  # the listing worked
    offenders = [
        str(p.relative_to(REPO))
        for p in files
        if p.is_file()
        and not p.is_symlink()
        and (OUTSIDE in (data := p.read_bytes()) or OUTSIDE_JOINED.search(data))
    ]
    assert offenders == []


def test_relative_markdown_links_resolve_inside_the_repo() -> None:
    pages = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]
    assert (REPO / "docs" / "METHOD.md") in pages and (REPO / "docs" / "INTERFACES.md") in pages
    broken = {str(p.relative_to(REPO)): links for p in pages if (links := broken_links(p, REPO))}
    assert broken == {}


def test_link_check_catches_a_missing_file_and_a_link_out_of_the_repo(tmp_path: Path) -> None:
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "A.md").write_text("# A\n")
    page = tmp_path / "README.md"
    page.write_text(
        "[ok](docs/A.md) [ok too](docs/A.md#a) [url](https://example.org/x.md) [anchor](#top)\n"
        '[missing](docs/B.md) [outside](../elsewhere/C.md "title")\n'
    )
    (tmp_path.parent / "elsewhere").mkdir(exist_ok=True)
    (tmp_path.parent / "elsewhere" / "C.md").write_text("exists, but outside\n")
    assert broken_links(page, tmp_path) == ["docs/B.md", "../elsewhere/C.md"]
