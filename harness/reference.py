"""A reference commit's code beside this tree's, for benchmarks that compare the two in one run.

A benchmark measured on a shared machine compares figures taken in the same run,
alternately, so that the load weighs on both alike. :func:`reference_tree`
extracts the reference commit's packages with ``git archive`` into a temporary
directory (its own numba cache beside it: the machine code of a tree at another
path is compiled once per run, and the user's cache is left alone);
:func:`run_measurement` runs a benchmark script in a subprocess with a tree on
``PYTHONPATH`` and returns the JSON object its last line printed. The script is
this tree's, the measured code the tree's: the benchmark's code is the same for
both.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

__all__ = [
    "NUMBA_CACHE",
    "PRODUCT_PACKAGES",
    "REPO",
    "reference_tree",
    "run_measurement",
    "tree_env",
]

#: The repository this module belongs to.
REPO = Path(__file__).resolve().parents[1]
#: The installed packages (what a reference tree holds).
PRODUCT_PACKAGES = ("companion", "rotorlink", "sitl_sim")
#: A tree's own numba cache directory, when it has one (a reference tree does).
NUMBA_CACHE = ".numba-cache"


@contextmanager
def reference_tree(
    rev: str | None, packages: Sequence[str] = PRODUCT_PACKAGES, repo: Path = REPO
) -> Iterator[Path | None]:
    """``packages`` of commit ``rev`` extracted into a temporary directory (None: no reference).

    The directory, and the tree's numba cache in it, live as long as the context.

    Raises
    ------
    subprocess.CalledProcessError
        ``rev`` is not a commit of ``repo`` (or lacks one of ``packages``).
    """
    if rev is None or rev == "none":
        yield None
        return
    with tempfile.TemporaryDirectory(prefix="rotor-health-ref-") as tmp:
        tree = Path(tmp)
        archive = subprocess.run(
            ["git", "-C", str(repo), "archive", rev, *packages],
            check=True,
            capture_output=True,
        ).stdout
        subprocess.run(["tar", "-x", "-C", str(tree)], input=archive, check=True)
        (tree / NUMBA_CACHE).mkdir()
        yield tree


def tree_env(tree: Path, env: dict[str, str] | None = None) -> dict[str, str]:
    """The environment that runs ``tree``'s code: it first on ``PYTHONPATH``, and its
    own numba cache when it has one (:data:`NUMBA_CACHE`, as :func:`reference_tree` makes)."""
    out = {**os.environ, "PYTHONPATH": str(tree), **(env or {})}
    if (tree / NUMBA_CACHE).is_dir():
        out["NUMBA_CACHE_DIR"] = str(tree / NUMBA_CACHE)
    return out


def run_measurement(
    tree: Path, script: Path, args: Sequence[str], env: dict[str, str] | None = None
) -> dict[str, Any]:
    """Run ``python script *args`` on ``tree``'s code; the JSON object of its last output line.

    Raises
    ------
    subprocess.CalledProcessError
        The script failed (its stderr is in the exception).
    """
    out = subprocess.run(
        [sys.executable, str(script), *args],
        cwd=tree,
        env=tree_env(tree, env),
        check=True,
        capture_output=True,
        text=True,
    )
    return dict(json.loads(out.stdout.strip().splitlines()[-1]))
