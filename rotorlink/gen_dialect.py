"""Regenerate the rotor-health MAVLink dialect module with pymavlink's mavgen.

Run ``python -m rotorlink.gen_dialect`` after changing
``rotorlink/rotorhealth.xml`` (or after upgrading pymavlink) and commit
``rotorlink/dialect_gen/rotorhealth.py``. A test regenerates the module and
checks it is identical to the committed one.

Notes
-----
``rotorhealth.xml`` includes ``common.xml``, which we do not ship: mavgen resolves
includes relative to the including file, so the generator copies our XML into a
scratch directory next to the installed pymavlink's own ``common.xml`` and the
files it includes (``standard.xml``, ``minimal.xml``). Nothing is written into
site-packages.
"""

from __future__ import annotations

import contextlib
import io
import re
import shutil
import sys
import tempfile
from pathlib import Path

__all__ = [
    "DEFAULT_OUTPUT",
    "DIALECT_XML",
    "generate",
    "generate_source",
    "installed_pymavlink_version",
    "main",
    "recorded_pymavlink_version",
]

_HERE = Path(__file__).resolve().parent
DIALECT_XML = _HERE / "rotorhealth.xml"
DEFAULT_OUTPUT = _HERE / "dialect_gen" / "rotorhealth.py"

_INCLUDE_RE = re.compile(r"<include>\s*([^<\s]+)\s*</include>")


def _pymavlink_xml_dir() -> Path:
    import pymavlink

    return Path(pymavlink.__file__).resolve().parent / "dialects" / "v20"


def installed_pymavlink_version() -> str:
    """Version of the installed pymavlink distribution."""
    from importlib.metadata import version

    return version("pymavlink")


def recorded_pymavlink_version(module_path: Path = DEFAULT_OUTPUT) -> str | None:
    """The pymavlink version that generated ``module_path`` (None if unrecorded)."""
    with module_path.open(encoding="utf-8") as f:
        first = f.readline()
    prefix = "# mavgen of pymavlink "
    return first[len(prefix) :].strip() if first.startswith(prefix) else None


def _copy_includes(xml_path: Path, source_dir: Path, dest_dir: Path, seen: set[str]) -> None:
    """Copy every file ``xml_path`` includes (transitively) from ``source_dir``."""
    for name in _INCLUDE_RE.findall(xml_path.read_text(encoding="utf-8")):
        if name in seen:
            continue
        seen.add(name)
        src = source_dir / name
        if not src.is_file():
            raise FileNotFoundError(
                f"{name} (included by {xml_path.name}) not found in {source_dir}"
            )
        shutil.copyfile(src, dest_dir / name)
        _copy_includes(src, source_dir, dest_dir, seen)


def generate_source(xml_path: Path = DIALECT_XML) -> str:
    """Return the Python source mavgen produces for ``xml_path`` (MAVLink 2)."""
    from pymavlink.generator import mavgen

    with tempfile.TemporaryDirectory(prefix="rh-mavgen-") as tmp:
        work = Path(tmp)
        staged = work / xml_path.name
        shutil.copyfile(xml_path, staged)
        _copy_includes(staged, _pymavlink_xml_dir(), work, set())
        out = work / "out" / "rotorhealth.py"
        out.parent.mkdir()
        opts = mavgen.Opts(str(out), wire_protocol="2.0", language="Python3", validate=False)
        chatter = io.StringIO()
        with contextlib.redirect_stdout(chatter):
            ok = mavgen.mavgen(opts, [str(staged)])
        if ok is False or not out.is_file():
            raise RuntimeError(f"mavgen failed:\n{chatter.getvalue()}")
        # The header records the generator version: another pymavlink release may
        # emit different (equally valid) code, which the staleness test must tell
        # apart from an edited XML.
        return f"# mavgen of pymavlink {installed_pymavlink_version()}\n" + out.read_text(
            encoding="utf-8"
        )


def generate(output: Path = DEFAULT_OUTPUT, xml_path: Path = DIALECT_XML) -> Path:
    """Write the generated dialect module to ``output`` and return its path."""
    output.parent.mkdir(parents=True, exist_ok=True)
    output.write_text(generate_source(xml_path), encoding="utf-8")
    return output


def main(argv: list[str] | None = None) -> int:
    """Command-line entry: optional output path as the only argument."""
    args = sys.argv[1:] if argv is None else argv
    path = generate(Path(args[0])) if args else generate()
    print(path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
