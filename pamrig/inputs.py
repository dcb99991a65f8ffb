"""What a path given as an input is, found without opening it.

A named pipe blocks the open until a writer comes, a device such as /dev/zero reads for
ever: every file a command reads (run files, recordings, tables, parameter, configuration
and schedule files) is looked at first, and anything but a regular file is one line."""

from __future__ import annotations

import os
import stat

#: what a path that is not a regular file is, by its stat mode
_SPECIAL = ((stat.S_ISFIFO, "a named pipe (FIFO)"), (stat.S_ISSOCK, "a socket"),
            (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"))


def not_a_file(mode: int) -> str | None:
    """What a path of stat ``mode`` is if it is not a regular file ("a named pipe (FIFO)",
    "a folder", ...), or None."""
    if stat.S_ISREG(mode):
        return None
    if stat.S_ISDIR(mode):
        return "a folder"
    return next((name for test, name in _SPECIAL if test(mode)), "not a file")


def input_problem(path) -> str | None:
    """Why ``path`` cannot be read as an input file ("no such file", "is a folder", "is a
    named pipe (FIFO), not a regular file", ...), or None for a regular file."""
    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError:
        return "no such file"
    except OSError as exc:
        return f"cannot be read ({exc.strerror or exc})"
    what = not_a_file(mode)
    if what is None:
        return None
    return "is a folder" if what == "a folder" else f"is {what}, not a regular file"
