"""What made a run file: the root attribute ``provenance`` (JSON, docs/file-format.md).

Keys: ``command_line`` (list), ``host``, ``user``, ``timezone``, ``versions`` (pamrig,
Python, numpy, scipy, h5py, HDF5, numba, nidaqmx), ``device`` (the NI device's product
type and serial number, the serial board's description, or null on the simulated rig),
``parameter_set`` (``{"name", "sha256"}`` of a simulated rig's parameter set, else
null) and, for imported recordings, ``source`` (``{"file", "size", "sha256", "channel",
"units"}``). Collecting it never fails a run: what cannot be found is null.
"""

from __future__ import annotations

import getpass
import hashlib
import json
import platform
import socket
import sys
from datetime import datetime
from importlib import metadata
from pathlib import Path

from . import __version__

#: distributions whose versions are recorded (by their installed metadata: nothing is imported)
DISTRIBUTIONS = ("numpy", "scipy", "h5py", "numba", "nidaqmx")


def _version(dist: str) -> str | None:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return None


def versions() -> dict:
    out: dict[str, str | None] = {"pamrig": __version__, "python": platform.python_version()}
    out.update({d: _version(d) for d in DISTRIBUTIONS})
    try:
        import h5py
        out["hdf5"] = h5py.version.hdf5_version
    except ImportError:  # pragma: no cover - h5py is a dependency
        out["hdf5"] = None
    return out


def command_line(argv: list[str] | None = None) -> list[str]:
    """The command as typed: ``pamrig`` for the entry point or ``python -m pamrig``."""
    argv = list(sys.argv if argv is None else argv)
    if argv and (Path(argv[0]).name in ("pamrig", "pamrig.exe", "__main__.py")):
        argv[0] = "pamrig"
    return argv


def _user() -> str | None:
    try:
        return getpass.getuser()
    except Exception:  # no user name in the environment nor the password database
        return None


def timezone() -> str:
    """The local time zone's name and offset, e.g. ``"CET (UTC+01:00)"``."""
    now = datetime.now().astimezone()
    off = now.strftime("%z")
    return f"{now.tzname()} (UTC{off[:3]}:{off[3:]})" if off else str(now.tzname())


def sha256_text(text: str) -> str:
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def sha256_file(path: Path, chunk: int = 1 << 20) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()


def parameter_set(model_parameters: dict | None) -> dict | None:
    """Name and SHA-256 of a simulated rig's parameter set: the hash is over the set's
    values as canonical JSON (sorted keys), so two runs of the same values hash alike."""
    if not model_parameters or not isinstance(model_parameters.get("parameters"), dict):
        return None
    p = model_parameters["parameters"]
    canonical = json.dumps(p, sort_keys=True, separators=(",", ":"), default=str)
    return {"name": p.get("name"), "sha256": sha256_text(canonical)}


def device_of(rig) -> dict | None:
    """The device a rig runs on, when its backend can tell (:class:`SupportsDeviceInfo`)."""
    from drivers.protocols import SupportsDeviceInfo
    if not isinstance(rig, SupportsDeviceInfo):
        return None
    try:
        return rig.device_info()
    except Exception as exc:  # a provenance detail must not fail the run
        return {"error": str(exc)}


def collect(*, device: dict | None = None, parameter_set: dict | None = None,
            source: dict | None = None, argv: list[str] | None = None) -> dict:
    out = {"command_line": command_line(argv), "host": socket.gethostname(), "user": _user(),
           "timezone": timezone(), "versions": versions(), "device": device,
           "parameter_set": parameter_set}
    if source is not None:
        out["source"] = source
    return out


def of_rig(rig, model_parameters: dict | None = None) -> dict:
    """The provenance of a run recorded on ``rig``."""
    return collect(device=device_of(rig), parameter_set=parameter_set(model_parameters))
