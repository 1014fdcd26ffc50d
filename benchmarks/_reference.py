"""The reference tree of a benchmark: a commit's sources extracted beside this tree.

Benchmarks compare this tree against a reference commit measured in the same run
(the machine's load then weighs on both alike). The reference is ``git archive``
of that commit's packages, extracted into a temporary directory and run in a
subprocess with ``PYTHONPATH`` (and the working directory) set to it::

    with reference_tree("444f68a", "companion", "rotorlink") as ref:
        subprocess.run([sys.executable, "-m", "companion", ...], **tree_run_kwargs(ref))
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

__all__ = ["ROOT", "reference_tree", "tree_env", "tree_run_kwargs"]

#: This tree (the repository the benchmarks live in).
ROOT = Path(__file__).resolve().parents[1]


@contextlib.contextmanager
def reference_tree(rev: str, *paths: str) -> Iterator[Path]:
    """``paths`` of commit ``rev`` extracted into a temporary directory (removed on exit).

    Raises
    ------
    subprocess.CalledProcessError
        ``rev`` is not a commit of this repository, or it lacks one of ``paths``.
    """
    with tempfile.TemporaryDirectory(prefix="bench-ref-") as tmp:
        tree = Path(tmp) / "ref"
        tree.mkdir()
        archive = subprocess.run(
            ["git", "-C", str(ROOT), "archive", rev, *paths], check=True, capture_output=True
        ).stdout
        subprocess.run(["tar", "-x", "-C", str(tree)], input=archive, check=True)
        yield tree


def tree_env(tree: Path, **extra: str) -> dict[str, str]:
    """This process's environment with ``PYTHONPATH`` on ``tree`` (its packages win)."""
    return {**os.environ, "PYTHONPATH": str(tree), **extra}


def tree_run_kwargs(tree: Path) -> dict[str, Any]:
    """``subprocess`` arguments that run Python code from ``tree``: its cwd and PYTHONPATH."""
    return {"cwd": tree, "env": tree_env(tree)}
