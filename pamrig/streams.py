"""The standard streams of a command: writing to them never fails it.

A command started with stdout or stderr closed (``>&-``), or whose reader goes away
(``| head -1``), or whose terminal hangs up, goes on and exits as it would have: what it
writes there goes to os.devnull.
"""

from __future__ import annotations

import os
import sys


def isatty(stream) -> bool:
    """Whether ``stream`` is a terminal (False for a closed or missing one)."""
    try:
        return stream is not None and bool(stream.isatty())
    except (OSError, ValueError, AttributeError):
        return False


def to_devnull(stream) -> None:
    """Point ``stream``'s descriptor at os.devnull: what it still holds, and whatever is
    written to that descriptor later (the interpreter's last flush, a library's own
    messages), goes nowhere instead of failing."""
    try:
        fd = stream.fileno()
        null = os.open(os.devnull, os.O_WRONLY)
        try:
            os.dup2(null, fd)
        finally:
            os.close(null)
        stream.flush()
    except (OSError, ValueError, AttributeError):
        pass


class Guarded:
    """sys.stdout or sys.stderr such that writing to it never fails a command: once a write
    or a flush fails (a pipe whose reader is gone, ``| head -1``; a full disk; a terminal
    hung up), the stream goes to os.devnull and the command goes on as it would.
    Everything else (fileno, isatty, encoding, ...) is the stream's own."""

    def __init__(self, stream, text: bool = True):
        self._stream = stream
        self._text = text
        self._gone = False
        self._buffer = None

    def write(self, data):
        if isinstance(data, str) != self._text:   # refused as the stream refuses it (click tells
            return self._stream.write(data)       # a text stream from a binary one by that)
        if not self._gone:
            try:
                return self._stream.write(data)
            except BlockingIOError:   # a non-blocking descriptor that is full: this much is lost
                pass
            except (OSError, ValueError):
                self._lose()
        return len(data)

    def writelines(self, lines) -> None:
        for line in lines:
            self.write(line)

    def flush(self) -> None:
        if not self._gone:
            try:
                self._stream.flush()
            except BlockingIOError:
                pass
            except (OSError, ValueError):
                self._lose()

    def isatty(self) -> bool:
        return not self._gone and isatty(self._stream)

    @property
    def buffer(self):
        if self._buffer is None:
            self._buffer = Guarded(self._stream.buffer, text=False)
        return self._buffer

    def _lose(self) -> None:
        self._gone = True
        to_devnull(self._stream)

    def __getattr__(self, name):
        if name == "_stream":   # not set up yet (a copy being made)
            raise AttributeError(name)
        return getattr(self._stream, name)


def guard_streams() -> tuple:
    """Standard streams a command can always write to; what they were, for :func:`restore_streams`.

    A descriptor 0, 1 or 2 the command was started without (``>&-``, ``2>&-``) is opened
    on os.devnull first, so that no file the command opens (a run file, say) gets it and
    no library's message to it lands in that file; Python has then set sys.stdout or
    sys.stderr to None, which becomes os.devnull too."""
    saved = (sys.stdin, sys.stdout, sys.stderr)
    opened = []
    for fd in (0, 1, 2):
        try:
            os.fstat(fd)
        except OSError:
            try:
                null = os.open(os.devnull, os.O_RDWR)
                if null != fd:
                    os.dup2(null, fd)
                    os.close(null)
            except OSError:
                pass
    if sys.stdin is None:
        sys.stdin = _devnull_stream(0, "r")
        opened.append(sys.stdin)
    for name, fd in (("stdout", 1), ("stderr", 2)):
        stream = getattr(sys, name)
        if stream is None:
            stream = _devnull_stream(fd, "w")
            opened.append(stream)
        if not isinstance(stream, Guarded):
            setattr(sys, name, Guarded(stream))
    return saved, opened


def _devnull_stream(fd: int, mode: str):
    """A text stream on ``fd`` if it is os.devnull's (as :func:`guard_streams` left it), else on os.devnull."""
    try:
        if os.path.samestat(os.fstat(fd), os.stat(os.devnull)):
            return open(fd, mode, encoding="utf-8", closefd=False)
    except OSError:
        pass
    return open(os.devnull, mode, encoding="utf-8")


def restore_streams(guarded: tuple) -> None:
    """The standard streams as they were before :func:`guard_streams`, once flushed
    (a closed or broken one quietly)."""
    saved, opened = guarded
    quiet_streams()
    for name, old in zip(("stdin", "stdout", "stderr"), saved):
        now = getattr(sys, name)
        if now is not old and (old is None or isinstance(now, Guarded)):
            setattr(sys, name, old)
    for stream in opened:
        try:
            stream.close()
        except (OSError, ValueError):
            pass


def quiet_streams() -> None:
    """stdout or stderr is gone (a closed pipe, ``| head -1``): write nothing more, fail nothing."""
    for name in ("stdout", "stderr"):
        stream = getattr(sys, name)
        if stream is None:
            continue
        try:
            stream.flush()
        except (OSError, ValueError):
            to_devnull(stream)
