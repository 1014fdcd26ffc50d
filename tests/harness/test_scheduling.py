"""The suite's order and worker groups (harness.scheduling)."""

from __future__ import annotations

from harness.scheduling import TestFacts, order_key, shared_fixture_groups


def facts(
    nodeid: str,
    *,
    integration: bool = False,
    slow: bool = False,
    timeout_s: float | None = None,
    shared: tuple[tuple[str, str], ...] = (),
) -> TestFacts:
    return TestFacts(nodeid, integration, slow, timeout_s, frozenset(shared))


def test_flights_first_longest_budget_first_and_modules_stay_together() -> None:
    tests = [
        facts("tests/a/test_unit.py::test_x"),
        facts("tests/a/test_stats.py::test_y", slow=True),
        facts("tests/b/test_sockets.py::test_z", integration=True),
        facts("tests/c/test_flight.py::test_quick", integration=True),
        facts("tests/c/test_flight.py::test_long", integration=True, slow=True, timeout_s=240),
        facts("tests/c/test_history.py::test_h", integration=True, slow=True, timeout_s=2400),
        facts("tests/a/test_unit.py::test_w"),
    ]
    key = order_key(tests)
    ordered = [t.nodeid for t in sorted(tests, key=lambda t: key[t.nodeid])]
    assert ordered == [
        "tests/c/test_history.py::test_h",
        # the module's quick test follows its long one, before any other module
        "tests/c/test_flight.py::test_quick",
        "tests/c/test_flight.py::test_long",
        "tests/b/test_sockets.py::test_z",
        "tests/a/test_stats.py::test_y",
        "tests/a/test_unit.py::test_x",
        "tests/a/test_unit.py::test_w",
    ]


def test_a_test_without_timeout_mark_counts_the_default_budget() -> None:
    tests = [
        facts("tests/m.py::short", integration=True, slow=True, timeout_s=120),
        facts("tests/n.py::unmarked", integration=True, slow=True),
        facts("tests/o.py::long", integration=True, slow=True, timeout_s=600),
    ]
    key = order_key(tests)
    assert sorted(key, key=key.__getitem__) == [
        "tests/o.py::long",
        "tests/n.py::unmarked",
        "tests/m.py::short",
    ]


def test_tests_linked_through_any_shared_fixture_share_one_group() -> None:
    flight = ("tests/r", "relay_flight")
    short = ("tests/r", "short_session")
    other = ("tests/s.py", "flight")
    tests = [
        facts("tests/r/test_a.py::t1", shared=(flight,)),
        facts("tests/r/test_b.py::t2", shared=(short,)),
        facts("tests/r/test_b.py::t3", shared=(flight, short)),  # links t1 and t2
        facts("tests/s.py::t4", shared=(other,)),
        facts("tests/s.py::t5"),
    ]
    groups = shared_fixture_groups(tests)
    assert groups["tests/r/test_a.py::t1"] == groups["tests/r/test_b.py::t2"]
    assert groups["tests/r/test_b.py::t3"] == groups["tests/r/test_a.py::t1"]
    assert groups["tests/s.py::t4"] != groups["tests/r/test_a.py::t1"]
    # named after the alphabetically first fixture of the set
    assert groups["tests/r/test_a.py::t1"] == "relay_flight@tests/r"
    assert groups["tests/s.py::t4"] == "flight@tests/s.py"
    assert "tests/s.py::t5" not in groups


def test_same_fixture_name_in_two_modules_is_two_groups() -> None:
    tests = [
        facts("tests/x.py::a", shared=(("tests/x.py", "flight"),)),
        facts("tests/y.py::b", shared=(("tests/y.py", "flight"),)),
    ]
    groups = shared_fixture_groups(tests)
    assert groups["tests/x.py::a"] != groups["tests/y.py::b"]
