"""The emulator stands apart from the service (docs/ARCHITECTURE.md).

Both programs speak the protocol of :mod:`rotorlink` (dialect, constants, stack
tables, signing key format and clock), which imports neither of them. ``sitl_sim``
imports of ``companion`` only the diagnosis core and the history test's pure
model (the campaign runs the product's own pipeline), and those reach no more of
the service than the exceptions they raise; the service never imports
``sitl_sim`` outside ``companion/demo.py``.
The development code stands outside the product: the product (``companion``,
``sitl_sim``, ``rotorlink``) imports nothing of ``harness``, ``tests`` or
``benchmarks``; ``harness`` (the tools tests and benchmarks share) imports nothing
of ``tests`` or ``benchmarks``; ``benchmarks`` imports nothing of ``tests``.
Checked statically with :mod:`ast` over every file (no import side effects):
``import``, ``from ... import`` (relative ones resolved), anywhere in a file
(inside functions and ``TYPE_CHECKING`` blocks too), and
``importlib.import_module`` / ``__import__`` with a literal name.
"""

from __future__ import annotations

import ast
import re
from collections.abc import Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: The protocol package both programs import; it imports neither.
SHARED_PROTOCOL = "rotorlink"

#: What sitl_sim may import of companion (each name and its submodules): the
#: diagnosis core and the history test's pure model (the history campaign runs the
#: service's own test).
SIM_MAY_IMPORT = (
    "companion.diagnosis",
    "companion.environment_model",
)

#: What those modules may pull in, transitively: themselves, the package around
#: them (its ``__init__`` runs) and the exceptions they raise.
CORE_MAY_REACH = (*SIM_MAY_IMPORT, "companion.errors")
PACKAGES_ON_THE_WAY = ("companion",)

#: Imports that break the rule, each with why it is still there and what would
#: remove it. An entry that is no longer needed fails the test below, so this
#: list only shrinks. (Empty since the protocol moved into rotorlink.)
KNOWN_EXCEPTIONS: dict[tuple[str, str], str] = {}

#: The installed product: what ``pyproject.toml`` packages.
PRODUCT = ("companion", "sitl_sim", SHARED_PROTOCOL)
#: The development code beside it, each with what it may not import (beyond the rule
#: that the product imports none of them): the shared test-and-bench tools, the
#: benchmarks and the tests.
HARNESS = "harness"
DEVELOPMENT = (HARNESS, "tests", "benchmarks")
DEVELOPMENT_MAY_NOT_IMPORT = {
    HARNESS: ("tests", "benchmarks"),
    "benchmarks": ("tests",),
}

#: The one companion module that may import sitl_sim (it starts the bundled emulator).
COMPANION_MAY_IMPORT_SIM = ("companion/demo.py",)

#: The companion's pure cores, at the top of ``companion/`` (each name and its
#: submodules): no sockets, no event loop, no database, no files.
CORES = (
    "companion.diagnosis",
    "companion.session",
    "companion.environment",
    "companion.environment_model",
    "companion.errors",
    "companion.excitation",
    "companion.history_records",
    "companion.history_report",
    "companion.offboard",
    "companion.reports",
    "companion.telemetry",
    "companion.trend",
    "companion.trigger",
)
#: The I/O adapters: everything that touches the outside (MAVLink link and vehicle
#: proxy, MQTT, the SQLite store, systemd notify, logging set-up).
ADAPTERS = "companion.adapters"
#: Entry points and wiring, also at the top: they import cores and adapters alike
#: (``config`` builds the adapters' configs, ``demo`` starts the bundled emulator).
WIRING = (
    "companion",
    "companion.__main__",
    "companion.cli",
    "companion.config",
    "companion.demo",
    "companion.service",
)
#: What no core may import, not even through another module: the I/O libraries.
#: (The protocol comes through :data:`SHARED_PROTOCOL`, not pymavlink.)
IO_MODULES = (
    "socket",
    "selectors",
    "ssl",
    "asyncio",
    "threading",
    "subprocess",
    "sqlite3",
    "aiomqtt",
    "serial",
    "pymavlink",
    "mavsdk",
)
#: Cores that need one of :data:`IO_MODULES` or an adapter anyway, each with why
#: (``(file, module)`` -> reason). None does today; this list only shrinks.
CORE_EXCEPTIONS: dict[tuple[str, str], str] = {}


def _module_file(module: str) -> Path | None:
    base = ROOT.joinpath(*module.split("."))
    for candidate in (base.with_suffix(".py"), base / "__init__.py"):
        if candidate.is_file():
            return candidate
    return None


def _package_of(path: Path) -> list[str]:
    """The package a file's relative imports start from (its directory)."""
    return list(path.relative_to(ROOT).parent.parts)


def imported_modules(path: Path, source: str | None = None) -> Iterator[tuple[int, str]]:
    """``(line, module)`` of every import in ``path`` (``from m import x`` gives ``m.x``
    when that is a module of this repository, else ``m``)."""
    tree = ast.parse(path.read_text() if source is None else source, filename=str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield node.lineno, alias.name
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                package = _package_of(path)
                package = package[: len(package) - (node.level - 1)]
                base = ".".join([*package, *([node.module] if node.module else [])])
            else:
                base = node.module or ""
            for alias in node.names:
                sub = f"{base}.{alias.name}"
                yield node.lineno, sub if _module_file(sub) is not None else base
        elif (
            isinstance(node, ast.Call)
            and (
                (isinstance(node.func, ast.Attribute) and node.func.attr == "import_module")
                or (isinstance(node.func, ast.Name) and node.func.id == "__import__")
            )
            and node.args
            and isinstance(node.args[0], ast.Constant)
            and isinstance(node.args[0].value, str)
        ):
            yield node.lineno, node.args[0].value


def imports_of(path: Path, package: str, source: str | None = None) -> list[tuple[int, str]]:
    """:func:`imported_modules` of ``path`` within ``package`` (a dotted name).

    A file with no line that could import ``package`` (``import package``,
    ``from package``, a relative import, ``import_module(`` / ``__import__(``)
    is not parsed: the generated dialect is megabytes.
    """
    text = path.read_text() if source is None else source
    could = re.compile(
        rf"^\s*(?:from|import)\s+(?:{re.escape(package.split('.')[0])}\b|\.)"
        r"|import_module\(|__import__\(",
        re.MULTILINE,
    )
    if not could.search(text):
        return []
    return [(n, m) for n, m in imported_modules(path, text) if _within(m, (package,))]


def _within(module: str, prefixes: tuple[str, ...]) -> bool:
    return any(module == p or module.startswith(p + ".") for p in prefixes)


def _rel(path: Path) -> str:
    return path.relative_to(ROOT).as_posix()


def forbidden_for_sim(module: str) -> bool:
    """Whether sitl_sim may not import ``module``."""
    return _within(module, ("companion",)) and not _within(module, SIM_MAY_IMPORT)


def sim_violations(paths: list[Path]) -> list[tuple[str, int, str]]:
    """``(file, line, module)`` of every companion import outside :data:`SIM_MAY_IMPORT`."""
    return [
        (_rel(path), line, module)
        for path in paths
        for line, module in imports_of(path, "companion")
        if forbidden_for_sim(module)
    ]


def _sim_files() -> list[Path]:
    files = sorted((ROOT / "sitl_sim").rglob("*.py"))
    assert len(files) > 20, "sitl_sim not found where this test expects it"
    return files


def test_sitl_sim_imports_of_companion_only_the_diagnosis_core() -> None:
    bad = [v for v in sim_violations(_sim_files()) if (v[0], v[2]) not in KNOWN_EXCEPTIONS]
    assert not bad, "sitl_sim imports the service (docs/ARCHITECTURE.md):\n" + "\n".join(
        f"{file}:{line}: imports {module}" for file, line, module in bad
    )


def test_known_exceptions_are_still_needed() -> None:
    seen = {(file, module) for file, _, module in sim_violations(_sim_files())}
    stale = sorted(set(KNOWN_EXCEPTIONS) - seen)
    assert not stale, f"fixed, remove from KNOWN_EXCEPTIONS: {stale}"


def test_what_sitl_sim_may_import_stays_within_the_core() -> None:
    """The allowed modules do not drag the service in behind them."""
    start = {
        module
        for path in _sim_files()
        for _, module in imports_of(path, "companion")
        if _within(module, SIM_MAY_IMPORT)
    }
    assert start, "sitl_sim imports nothing of companion: this test checks nothing"
    seen: set[str] = set()
    todo = sorted(start)
    bad: list[str] = []
    while todo:
        module = todo.pop()
        parts = module.split(".")
        for k in range(1, len(parts) + 1):
            name = ".".join(parts[:k])
            if name in seen:
                continue
            seen.add(name)
            path = _module_file(name)
            if path is None:
                continue
            for line, dep in imports_of(path, "companion"):
                if dep in PACKAGES_ON_THE_WAY or _within(dep, CORE_MAY_REACH):
                    todo.append(dep)
                else:
                    bad.append(f"{_rel(path)}:{line}: imports {dep}")
    assert "companion.diagnosis.decision" in seen  # the walk does follow imports
    assert not bad, "an allowed module imports more of the service:\n" + "\n".join(bad)


def test_companion_never_imports_sitl_sim_outside_its_demo() -> None:
    files = _companion_files()
    bad = [
        f"{_rel(path)}:{line}: imports {module}"
        for path in files
        if _rel(path) not in COMPANION_MAY_IMPORT_SIM
        for line, module in imports_of(path, "sitl_sim")
    ]
    assert not bad, "the service imports the emulator:\n" + "\n".join(bad)


def test_the_shared_protocol_imports_neither_program() -> None:
    files = sorted((ROOT / SHARED_PROTOCOL).rglob("*.py"))
    assert len(files) >= 5, f"{SHARED_PROTOCOL} not found where this test expects it"
    bad = [
        f"{_rel(path)}:{line}: imports {module}"
        for path in files
        for package in ("companion", "sitl_sim")
        for line, module in imports_of(path, package)
    ]
    assert not bad, f"{SHARED_PROTOCOL} imports a program:\n" + "\n".join(bad)


def test_sitl_sim_speaks_the_shared_protocol() -> None:
    """The emulator takes the dialect, stacks and signing from rotorlink (not a copy)."""
    used = {module for path in _sim_files() for _, module in imports_of(path, SHARED_PROTOCOL)}
    for module in ("rotorlink.dialect", "rotorlink.stacks", "rotorlink.signing"):
        assert module in used


def development_violations(
    files: list[Path], forbidden: tuple[str, ...]
) -> list[tuple[str, int, str]]:
    """``(file, line, module)`` of every import in ``files`` of a package in ``forbidden``."""
    return [
        (_rel(path), line, module)
        for path in files
        for package in forbidden
        for line, module in imports_of(path, package)
    ]


def _files_of(folder: str, at_least: int) -> list[Path]:
    files = sorted((ROOT / folder).rglob("*.py"))
    assert len(files) >= at_least, f"{folder} not found where this test expects it"
    return files


def test_the_product_imports_no_development_code() -> None:
    files = [path for package in PRODUCT for path in _files_of(package, 5)]
    bad = development_violations(files, DEVELOPMENT)
    assert not bad, "the product imports the harness, tests or benchmarks:\n" + "\n".join(
        f"{file}:{line}: imports {module}" for file, line, module in bad
    )


def test_benchmarks_import_nothing_from_tests() -> None:
    bad = development_violations(
        _files_of("benchmarks", 5), DEVELOPMENT_MAY_NOT_IMPORT["benchmarks"]
    )
    assert not bad, f"a benchmark imports the tests (shared tools go in {HARNESS}/):\n" + "\n".join(
        f"{file}:{line}: imports {module}" for file, line, module in bad
    )


def test_the_harness_imports_neither_tests_nor_benchmarks() -> None:
    bad = development_violations(_files_of(HARNESS, 5), DEVELOPMENT_MAY_NOT_IMPORT[HARNESS])
    assert not bad, f"{HARNESS} imports the tests or the benchmarks:\n" + "\n".join(
        f"{file}:{line}: imports {module}" for file, line, module in bad
    )


def test_the_benchmarks_and_the_tests_do_use_the_harness() -> None:
    """The rules above look at the right files: both sides import the shared tools."""
    for folder in ("benchmarks", "tests"):
        used = {m for path in _files_of(folder, 5) for _, m in imports_of(path, HARNESS)}
        assert f"{HARNESS}.flight" in used, folder


@pytest.mark.parametrize(
    ("where", "source", "forbidden"),
    [
        ("benchmarks/probe.py", "from tests.sitl_sim.conftest import Emulator", ("tests",)),
        ("benchmarks/probe.py", "def f():\n    import tests.conftest", ("tests",)),
        ("harness/probe.py", "from tests.conftest import MqttBroker", ("tests",)),
        (
            "harness/probe.py",
            "import importlib\nimportlib.import_module('benchmarks')",
            ("benchmarks",),
        ),
        ("companion/adapters/probe.py", "from harness.flight import RelayFlight", DEVELOPMENT),
        ("sitl_sim/probe.py", "import tests.conftest", DEVELOPMENT),
        ("rotorlink/probe.py", "from benchmarks import bench_soak", DEVELOPMENT),
    ],
)
def test_the_development_check_sees_a_forbidden_import(
    where: str, source: str, forbidden: tuple[str, ...]
) -> None:
    path = ROOT / where
    found = [m for package in forbidden for _, m in imports_of(path, package, source)]
    assert found and all(_within(m, forbidden) for m in found)


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _companion_files() -> list[Path]:
    files = sorted((ROOT / "companion").rglob("*.py"))
    assert len(files) > 40, "companion not found where this test expects it"
    return files


def test_every_companion_module_is_a_core_an_adapter_or_wiring() -> None:
    unplaced = [
        _rel(path)
        for path in _companion_files()
        if not _within(_module_name(path), (*CORES, ADAPTERS)) and _module_name(path) not in WIRING
    ]
    assert not unplaced, (
        "say whether each is a pure core (CORES), an I/O adapter (companion/adapters/) "
        "or wiring (WIRING):\n" + "\n".join(unplaced)
    )


def _first_party_and_io(path: Path) -> list[tuple[int, str]]:
    """The imports of ``path`` that the core rule looks at (one regex per name first:
    the generated dialect is megabytes and imports none of them)."""
    found: list[tuple[int, str]] = []
    for package in ("companion", SHARED_PROTOCOL, "sitl_sim", *IO_MODULES):
        found += imports_of(path, package)
    return sorted(set(found))


def core_violations() -> tuple[list[tuple[str, int, str]], set[str]]:
    """``(file, line, module)`` of every adapter, wiring, emulator or I/O module a
    core reaches (through the cores and the shared protocol), and what was seen."""
    todo = [path for path in _companion_files() if _within(_module_name(path), CORES)]
    seen = {_module_name(path) for path in todo}
    bad: list[tuple[str, int, str]] = []
    while todo:
        path = todo.pop()
        for line, dep in _first_party_and_io(path):
            if _within(dep, IO_MODULES) or not _within(dep, (*CORES, SHARED_PROTOCOL)):
                if dep != "companion":  # the package's __init__ (it imports nothing)
                    bad.append((_rel(path), line, dep))
                continue
            parts = dep.split(".")
            for k in range(1, len(parts) + 1):
                name = ".".join(parts[:k])
                file = _module_file(name)
                if name not in seen and file is not None:
                    seen.add(name)
                    todo.append(file)
    return bad, seen


def test_cores_import_no_adapter_and_no_io() -> None:
    bad, seen = core_violations()
    assert "companion.diagnosis.decision" in seen  # the walk does follow imports
    assert "rotorlink.stacks" in seen  # and into the shared protocol
    bad = [v for v in bad if (v[0], v[2]) not in CORE_EXCEPTIONS]
    assert not bad, "a pure core reaches I/O or the service's edge:\n" + "\n".join(
        f"{file}:{line}: imports {module}" for file, line, module in bad
    )


def test_core_exceptions_are_still_needed() -> None:
    seen = {(file, module) for file, _, module in core_violations()[0]}
    stale = sorted(set(CORE_EXCEPTIONS) - seen)
    assert not stale, f"fixed, remove from CORE_EXCEPTIONS: {stale}"


@pytest.mark.parametrize(
    "source",
    [
        "import asyncio",
        "from companion.adapters.mqtt import MqttReporter",
        "from companion.adapters import history",
        "import sqlite3",
        "from pymavlink import mavutil",
        "from companion.service import RotorHealthService",
        "def f():\n    import socket",
    ],
)
def test_the_core_check_sees_io_and_adapters(source: str) -> None:
    where = ROOT / "companion" / "probe.py"
    found = [
        m for package in ("companion", *IO_MODULES) for _, m in imports_of(where, package, source)
    ]
    assert found
    assert all(_within(m, IO_MODULES) or not _within(m, CORES) for m in found)


@pytest.mark.parametrize(
    ("source", "module"),
    [
        ("from companion.session import DiagnosticSession", "companion.session"),
        ("import companion.adapters.mqtt as m", "companion.adapters.mqtt"),
        ("from companion.adapters import history", "companion.adapters.history"),
        ("from companion.adapters.mavlink import signing", "companion.adapters.mavlink.signing"),
        ("from ... import config", "companion.config"),
        ("def f():\n    from companion.errors import LinkError", "companion.errors"),
        ("import importlib\nimportlib.import_module('companion.service')", "companion.service"),
        ("__import__('companion.cli')", "companion.cli"),
    ],
)
def test_the_check_sees_every_form_of_import(source: str, module: str) -> None:
    # A file two packages below companion/, so that "..." means companion.
    where = ROOT / "companion" / "adapters" / "mavlink" / "probe.py"
    found = [m for _, m in imports_of(where, "companion", source)]
    assert module in found
    assert forbidden_for_sim(module)


def test_allowed_imports_pass_the_check() -> None:
    where = ROOT / "sitl_sim" / "probe.py"
    source = (
        "from rotorlink.dialect import mavlink\n"
        "from rotorlink import stacks\n"
        "from companion.diagnosis.result import Verdict\n"
        "import numpy\n"
    )
    found = sorted(m for _, m in imported_modules(where, source))
    assert sorted(m for _, m in imports_of(where, "companion", source)) == found[:1]
    assert sorted(m for _, m in imports_of(where, SHARED_PROTOCOL, source)) == found[2:4]
    assert found == [
        "companion.diagnosis.result",
        "numpy",
        "rotorlink.dialect",
        "rotorlink.stacks",
    ]
    assert not any(forbidden_for_sim(m) for m in found)
