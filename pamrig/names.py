"""The lab's experiment names: parse, check and format them.

Each kind declares its own grammar (:mod:`pamrig.kinds`): running test
``p<bar>a<setting>sp<percent>[v<n>][suffix]`` (e.g. ``p7a15sp86v1``), vibration test
``p<bar>a<degrees>[v<n>]`` (e.g. ``p8a40v1``), the arm's ``arm-sequence``,
``arm-step<deg>``, ``arm-sine<deg>``, and any registered by a plug-in. This module
parses a name through the registry and finds the free versions of a name in a folder.
"""

from __future__ import annotations

import re
from pathlib import Path

from .kinds import NameError_, grammar, parse
from .kinds.arm import MAX_ARM_DEG, ArmName
from .kinds.base import ExperimentName
from .kinds.running import SUFFIXES, RunningName
from .kinds.vibration import VibrationName

__all__ = ["ArmName", "ExperimentName", "MAX_ARM_DEG", "NameError_", "RunningName", "SUFFIXES", "VibrationName",
           "existing_versions", "grammar", "next_version", "parse"]


def existing_versions(out_dir: Path, base: str) -> list[int]:
    """Versions of ``base`` that already have a run file in ``out_dir``."""
    pattern = re.compile(rf"^{re.escape(base)}v(\d+)\.h5$")
    if not out_dir.is_dir():
        return []
    return sorted(int(m[1]) for p in out_dir.iterdir() if (m := pattern.match(p.name)))


def next_version(out_dir: Path, base: str) -> int:
    versions = existing_versions(out_dir, base)
    return (versions[-1] + 1) if versions else 1


def run_file_path(out_dir: Path, name):
    """``(name, path)`` of a new run file in ``out_dir``: the next free version when the
    name has none; ``FileExistsError`` (one line) when a given version is taken, since a
    run file is never overwritten."""
    if name.version is None:
        name = name.with_version(next_version(out_dir, name.base))
    path = out_dir / f"{name.format()}.h5"
    if path.exists():
        raise FileExistsError(f"{path} exists and a run file is never overwritten; leave out the version "
                              f"to get the next free one (v{next_version(out_dir, name.base)})")
    return name, path
