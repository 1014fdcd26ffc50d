"""Log format: journald priority prefixes under systemd, timestamps elsewhere."""

from __future__ import annotations

import errno
import io
import logging
import os
import re
from collections.abc import Iterator
from pathlib import Path

import pytest

from companion.adapters.logsetup import parse_level, running_under_journal, setup_logging
from companion.errors import ConfigError


@pytest.fixture(autouse=True)
def _restore_root() -> Iterator[None]:
    root = logging.getLogger()
    handlers, level = list(root.handlers), root.level
    yield
    root.handlers[:] = handlers
    root.setLevel(level)


def test_journal_prefixes_every_line_and_no_timestamp() -> None:
    buf = io.StringIO()
    setup_logging("debug", stream=buf, env={"JOURNAL_STREAM": "1:2"})
    log = logging.getLogger("companion.x")
    log.debug("d")
    log.info("i")
    log.warning("w")
    log.error("two\nlines")
    log.critical("c")
    assert buf.getvalue().splitlines() == [
        "<7>companion.x: d",
        "<6>companion.x: i",
        "<4>companion.x: w",
        "<3>companion.x: two",
        "<3>lines",
        "<2>companion.x: c",
    ]


def test_console_format_has_timestamp_and_level() -> None:
    buf = io.StringIO()
    setup_logging("info", stream=buf, env={})
    logging.getLogger("companion.y").info("hello")
    logging.getLogger("companion.y").debug("hidden")
    lines = buf.getvalue().splitlines()
    assert len(lines) == 1
    assert re.fullmatch(
        r"\d{4}-\d\d-\d\d \d\d:\d\d:\d\d\.\d{3} INFO +companion\.y: hello", lines[0]
    )


def test_setup_twice_does_not_duplicate() -> None:
    buf = io.StringIO()
    setup_logging("info", stream=buf, env={})
    setup_logging("info", stream=buf, env={})
    logging.getLogger("companion.z").info("once")
    assert buf.getvalue().count("once") == 1


def test_journal_detection_checks_the_descriptor(tmp_path: Path) -> None:
    with (tmp_path / "f").open("w") as f:
        st = os.fstat(f.fileno())
        assert running_under_journal(f, {"JOURNAL_STREAM": f"{st.st_dev}:{st.st_ino}"})
        assert not running_under_journal(f, {"JOURNAL_STREAM": f"{st.st_dev}:{st.st_ino + 1}"})
        assert not running_under_journal(f, {})


def test_parse_level() -> None:
    assert parse_level("WARNING") == logging.WARNING
    assert parse_level("debug") == logging.DEBUG
    assert parse_level(15) == 15
    with pytest.raises(ConfigError, match="verbose"):
        parse_level("verbose")


def _asyncio_error(exc: BaseException, callback: str) -> None:
    try:
        raise exc
    except BaseException:
        logging.getLogger("asyncio").error("Exception in callback %s", callback, exc_info=True)


def test_aiomqtt_closed_socket_race_is_demoted_other_errors_stay() -> None:
    buf = io.StringIO()
    setup_logging("info", stream=buf, env={"JOURNAL_STREAM": "1:2"})
    _asyncio_error(
        OSError(errno.EBADF, "Bad file descriptor"), "BaseSelectorEventLoop.add_writer(15)"
    )
    assert buf.getvalue() == ""
    _asyncio_error(OSError(errno.EPIPE, "Broken pipe"), "BaseSelectorEventLoop.add_writer(15)")
    _asyncio_error(OSError(errno.EBADF, "Bad file descriptor"), "something_else()")
    assert buf.getvalue().count("<3>asyncio: Exception in callback") == 2

    debug = io.StringIO()
    setup_logging("debug", stream=debug, env={"JOURNAL_STREAM": "1:2"})
    _asyncio_error(
        OSError(errno.EBADF, "Bad file descriptor"), "BaseSelectorEventLoop.add_reader(9)"
    )
    assert debug.getvalue().startswith("<7>asyncio: Exception in callback")
