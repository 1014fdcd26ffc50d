"""The serial-port link: ``os.open`` + ``termios`` + ``loop.add_reader``, no thread."""

from __future__ import annotations

import asyncio
import errno
import os
import termios
import tty
from typing import Any

from companion.adapters.mavlink.link.core import _MAX_WRITE_BUFFER_BYTES, Link
from companion.adapters.mavlink.link.url import ConnectUrl
from companion.errors import LinkError

__all__ = ["SerialLink"]


class SerialLink(Link):
    """A raw serial port through ``os.open`` + ``termios`` + ``loop.add_reader``.

    Notes
    -----
    No pyserial and no thread: the descriptor is non-blocking, reads happen in the
    loop's reader callback, and writes that the driver cannot take at once are kept
    in a bounded buffer flushed from a writer callback.
    """

    def __init__(self, url: ConnectUrl, **kwargs: Any) -> None:
        super().__init__(name=str(url), **kwargs)
        self._url = url
        self._fd: int | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._wbuf = bytearray()

    async def _open(self) -> None:
        url = self._url
        speed = getattr(termios, f"B{url.baud}", None)
        if speed is None:
            raise LinkError(f"cannot open {url}: unsupported baud rate {url.baud}")
        try:
            fd = os.open(url.device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        except OSError as exc:
            raise LinkError(f"cannot open {url}: {exc.strerror or exc}") from exc
        try:
            tty.setraw(fd, termios.TCSANOW)
            attrs = termios.tcgetattr(fd)
            attrs[2] |= termios.CLOCAL | termios.CREAD
            attrs[2] &= ~termios.CRTSCTS
            attrs[4] = attrs[5] = speed
            termios.tcsetattr(fd, termios.TCSANOW, attrs)
        except termios.error as exc:
            os.close(fd)
            raise LinkError(f"cannot configure {url}: {exc}") from exc
        self._fd = fd
        self._loop = asyncio.get_running_loop()
        self._loop.add_reader(fd, self._on_readable)

    def _on_readable(self) -> None:
        fd = self._fd
        if fd is None:
            return
        while True:
            try:
                data = os.read(fd, 4096)
            except BlockingIOError:
                return
            except OSError as exc:
                self.close(LinkError(f"{self.name}: read failed: {exc.strerror or exc}"))
                return
            if not data:
                self.close(LinkError(f"{self.name}: device closed"))
                return
            self.feed(data)

    def _write(self, frame: bytes) -> bool:
        fd = self._fd
        if fd is None:
            return False
        if self._wbuf:
            if len(self._wbuf) + len(frame) > _MAX_WRITE_BUFFER_BYTES:
                return False
            self._wbuf += frame
            return True
        try:
            n = os.write(fd, frame)
        except BlockingIOError:
            n = 0
        except OSError as exc:
            if exc.errno in (errno.EIO, errno.ENXIO, errno.EBADF):
                return False
            raise LinkError(f"{self.name}: write failed: {exc.strerror or exc}") from exc
        if n < len(frame):
            self._wbuf += frame[n:]
            assert self._loop is not None
            self._loop.add_writer(fd, self._on_writable)
        return True

    def _on_writable(self) -> None:
        fd = self._fd
        if fd is None:
            return
        try:
            n = os.write(fd, self._wbuf)
        except BlockingIOError:
            return
        except OSError:
            n = len(self._wbuf)  # device gone: discard, the reader will report it
        del self._wbuf[:n]
        if not self._wbuf and self._loop is not None:
            self._loop.remove_writer(fd)

    def _close_transport(self) -> None:
        fd, self._fd = self._fd, None
        if fd is None:
            return
        if self._loop is not None:
            self._loop.remove_reader(fd)
            self._loop.remove_writer(fd)
        os.close(fd)
