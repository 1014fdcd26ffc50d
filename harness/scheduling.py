"""How ``make test`` spreads the suite over worker processes (pytest-xdist).

Most of the suite's wall time is a few flight tests that wait on simulated time
(the emulator at ``--speedup 2``, a real service, real sockets): minutes each, a
third of a core each. Run one after the other they leave the machine mostly
idle, so ``make test`` runs them side by side (``-n 3 --dist loadgroup``). Two
rules make that both fast and cheap:

- **Longest first.** A flight started last would run alone at the end while
  the other workers idle. :func:`order_key` puts the flights (integration and
  slow) first, longest budget (``timeout`` mark) first, then the other
  integration tests, then the rest. The workers take work as they free up, so
  the short tests fill the gaps.
- **A shared fixture stays on one worker.** Tests that share a fixture wider
  than one test (a module's calibrated flight, the reliability tests' session
  flight, a campaign run once per module) would each rebuild it on every worker
  they land on: a takeoff and two calibration sessions, about a minute.
  :func:`shared_fixture_groups` puts every test that uses such a fixture, or
  shares one with a test that does, in one group (xdist's ``xdist_group``);
  tests with function fixtures only are scheduled one by one.

Pure functions over plain data, so they are tested without pytest's internals
(``tests/conftest.py`` feeds them).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

__all__ = ["DEFAULT_TIMEOUT_S", "TestFacts", "order_key", "shared_fixture_groups"]

#: pytest-timeout's budget for a test without its own ``timeout`` mark (pyproject.toml).
DEFAULT_TIMEOUT_S = 300.0


@dataclass(frozen=True)
class TestFacts:
    """What the scheduler knows of one collected test.

    Attributes
    ----------
    nodeid
        pytest's node id, ``path::name[params]``.
    integration, slow
        Whether the test is marked so.
    timeout_s
        Its ``timeout`` mark [s], or None: the budget its author gave it, the
        cost estimate used for the order.
    shared_fixtures
        Fixtures it uses whose scope is wider than the function and that the
        project defines (``(defining node id, name)``: two ``flight`` fixtures of
        two modules are two fixtures).
    """

    __test__ = False  # not a test class, despite the name

    nodeid: str
    integration: bool
    slow: bool
    timeout_s: float | None
    shared_fixtures: frozenset[tuple[str, str]]

    @property
    def module(self) -> str:
        """The test file's path, the part of the node id before ``::``."""
        return self.nodeid.split("::", 1)[0]


def _cost_class(t: TestFacts) -> int:
    """0 a flight (integration and slow), 1 other integration, 2 slow, 3 the rest."""
    if t.integration:
        return 0 if t.slow else 1
    return 2 if t.slow else 3


def order_key(tests: Sequence[TestFacts]) -> dict[str, tuple[int, float]]:
    """Sort key per node id: cheapest class last, longest budget first within one.

    The key is the module's (its most expensive test's class, minus its largest
    timeout), so a stable sort keeps a module's tests together and in their order.
    """
    per_module: dict[str, tuple[int, float]] = {}
    for t in tests:
        cls = _cost_class(t)
        budget = t.timeout_s if t.timeout_s is not None else DEFAULT_TIMEOUT_S
        old = per_module.get(t.module)
        per_module[t.module] = (
            (cls, -budget) if old is None else (min(old[0], cls), min(old[1], -budget))
        )
    return {t.nodeid: per_module[t.module] for t in tests}


def shared_fixture_groups(tests: Iterable[TestFacts]) -> dict[str, str]:
    """``xdist_group`` name per node id, for tests linked by a shared fixture.

    Tests are linked when they use the same shared fixture; groups are the
    connected sets (union-find over fixtures). A group is named after its
    alphabetically first fixture, ``name@defining-node``. Tests with no shared
    fixture are not in the result.
    """
    parent: dict[tuple[str, str], tuple[str, str]] = {}

    def find(f: tuple[str, str]) -> tuple[str, str]:
        parent.setdefault(f, f)
        while parent[f] != f:
            parent[f] = parent[parent[f]]
            f = parent[f]
        return f

    users: list[tuple[str, list[tuple[str, str]]]] = []
    for t in tests:
        fixtures = sorted(t.shared_fixtures)
        if not fixtures:
            continue
        users.append((t.nodeid, fixtures))
        root = find(fixtures[0])
        for f in fixtures[1:]:
            other = find(f)
            if other != root:
                parent[max(other, root)] = min(other, root)
                root = min(other, root)
    names: Mapping[tuple[str, str], str] = {
        f: f"{find(f)[1]}@{find(f)[0] or 'root'}" for f in parent
    }
    return {nodeid: names[fixtures[0]] for nodeid, fixtures in users}
