"""Start a watcher beside a run (``pamrig run NAME --watch``).

The watcher is a separate process in its own session (Ctrl-C at the run's terminal does
not reach it), follows the newest run started from now on in the run's folder, and
stops a while after the run has ended: its stdin is a pipe from the run, which closes
however the run ends. The run never waits for it, and nothing that happens to the
watcher reaches the run.
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

#: how long a watcher started by a run keeps serving after the run has ended [s]
LINGER_S = 600.0
#: how long the run waits (in a thread, never blocking the run) for the watcher's URL [s]
URL_TIMEOUT_S = 20.0


def run_folder(out_dir: Path | None, config: Path | None) -> Path:
    """The folder the run will write to (``--out``, else the configuration's, else runs/)."""
    if out_dir is not None:
        return Path(out_dir)
    from ..config import ConfigError, load_config
    try:
        return load_config(config).out_dir
    except ConfigError:   # the run itself says what is wrong with the configuration
        return Path("runs")


def start_watcher(folder: Path, *, open_browser: bool, echo: Callable[[str], None],
                  linger_s: float = LINGER_S) -> subprocess.Popen | None:
    """Start ``pamrig watch FOLDER`` for the run about to start; say its URL through ``echo``."""
    args = [sys.executable, "-m", "pamrig", "watch", str(folder), "--port", "0",
            "--since", f"{time.time():.3f}", "--exit-with-parent", f"{linger_s:g}"]
    if not open_browser:
        args.append("--no-browser")
    kwargs: dict = {"start_new_session": True} if os.name == "posix" else {
        "creationflags": getattr(subprocess, "CREATE_NEW_PROCESS_GROUP", 0)}
    try:
        proc = subprocess.Popen(args, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                stderr=subprocess.DEVNULL, **kwargs)
    except OSError as exc:
        echo(f"watch: the watcher could not start ({exc}); the run goes on")
        return None

    def announce() -> None:
        assert proc.stdout is not None, "the watcher's stdout is a pipe"
        line = proc.stdout.readline().decode(errors="replace").strip()
        if line.startswith("http"):
            echo(f"watch: {line}  (watcher pid {proc.pid}; it stops {linger_s:g} s after the run)")
        else:
            echo("watch: the watcher did not start; the run goes on")
        proc.stdout.close()

    t = threading.Thread(target=announce, name="watch-url", daemon=True)
    t.start()
    return proc
