"""harness.reference: a reference commit's packages, run in place of this tree's."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

from harness.reference import NUMBA_CACHE, REPO, reference_tree, run_measurement, tree_env


def _at_head(path: str) -> bytes:
    return subprocess.run(
        ["git", "-C", str(REPO), "show", f"HEAD:{path}"], check=True, capture_output=True
    ).stdout


def test_the_reference_tree_holds_the_commits_packages_and_goes_away() -> None:
    with reference_tree("HEAD", ("rotorlink",)) as tree:
        assert tree is not None
        assert (tree / "rotorlink" / "signing.py").read_bytes() == _at_head("rotorlink/signing.py")
        assert not (tree / "sitl_sim").exists()
        env = tree_env(tree, {"X": "1"})
        assert (env["PYTHONPATH"], env["NUMBA_CACHE_DIR"], env["X"]) == (
            str(tree),
            str(tree / NUMBA_CACHE),
            "1",
        )
    assert not tree.exists()


def test_a_measurement_runs_the_trees_code_not_the_installed_one(tmp_path: Path) -> None:
    # The package is also installed (editable, from the main checkout): PYTHONPATH
    # must win, or a benchmark would measure this tree twice.
    script = tmp_path / "where.py"
    script.write_text(
        "import json, rotorlink\nprint('noise')\nprint(json.dumps({'f': rotorlink.__file__}))\n"
    )
    with reference_tree("HEAD", ("rotorlink",)) as tree:
        assert tree is not None
        got = run_measurement(tree, script, [])
        assert Path(got["f"]).resolve().is_relative_to(tree.resolve())


def test_no_reference_a_bad_revision_and_this_tree(monkeypatch: pytest.MonkeyPatch) -> None:
    with reference_tree("none") as tree:
        assert tree is None
    with pytest.raises(subprocess.CalledProcessError), reference_tree("no-such-rev-14"):
        pass
    # This tree keeps the user's numba cache.
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    env = tree_env(REPO)
    assert env["PYTHONPATH"] == str(REPO)
    assert "NUMBA_CACHE_DIR" not in env
