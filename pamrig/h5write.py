"""HDF5 files that cannot be written any more (a full disk): what went wrong, and how to
let go of such a file without a crash.

h5py reports a failed write as a ``RuntimeError`` (or an ``OSError`` without ``errno``)
whose text holds the system's ``errno``; :func:`write_error` makes it the ``OSError`` it
is. Once a write has failed, closing a dataset whose cached chunks cannot be written
leaves the HDF5 library (seen with HDF5 2.0.0) with a freed dataset it later touches:
closing the file, or the garbage collector freeing any of its objects, is then a
segmentation fault. A file in that state is given to :func:`abandon`: nothing of it is
closed or written again in this process; what it holds on disk stays as it is.
"""

from __future__ import annotations

import errno
import os
import re
from typing import Any

_ERRNO = re.compile(r"errno = (\d+)")

#: the HDF5 objects of abandoned files: held (and their HDF5 references raised) until the
#: process ends, so that neither Python nor a close ever makes HDF5 write or close them
_ABANDONED: list[Any] = []


def errno_of(exc: BaseException) -> int | None:
    """The system's ``errno`` under an error of h5py (or an ``OSError``), or None."""
    if isinstance(exc, OSError) and exc.errno is not None:
        return exc.errno
    if not isinstance(exc, (OSError, RuntimeError)):
        return None
    found = _ERRNO.search(str(exc))
    return int(found.group(1)) if found is not None else None


def write_error(exc: BaseException) -> OSError | None:
    """The ``OSError`` a failed HDF5 write is (any error of h5py or of the system while
    writing); None if ``exc`` is not an error of that kind (e.g. a Ctrl-C or a bug)."""
    if isinstance(exc, OSError) and exc.errno is not None:
        return exc
    if not isinstance(exc, (OSError, RuntimeError)):
        return None
    code = errno_of(exc)
    if code is not None:
        return OSError(code, os.strerror(code))
    return OSError(errno.EIO, (str(exc).splitlines() or ["input/output error"])[0][:200])


def reason(err: OSError) -> str:
    """What a failed write means for the user, in a few words."""
    if err.errno == errno.ENOSPC:
        return "the disk is full"
    if err.errno == errno.EDQUOT:
        return "the disk quota is exceeded"
    return err.strerror or str(err)


def abandon(f: Any) -> None:
    """Never close or write the h5py file ``f``, nor any object open in it, again in this
    process (the file descriptor stays open until the process ends)."""
    from h5py import h5f, h5i
    try:   # every object open in the file, the file among them
        ids = list(h5f.get_obj_ids(f.id, h5f.OBJ_ALL | h5f.OBJ_LOCAL))
    except Exception:
        ids = [f.id]
    for oid in ids:
        try:
            h5i.inc_ref(oid)
        except Exception:
            pass
        _ABANDONED.append(oid)


def discard(path: os.PathLike[str] | str) -> None:
    """Free the space of an abandoned file that is not kept, and remove it."""
    try:
        os.truncate(path, 0)
    except OSError:
        pass
    try:
        os.unlink(path)
    except OSError:
        pass
