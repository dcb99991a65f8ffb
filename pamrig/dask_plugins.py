"""Dask worker plugins of pamrig's local cluster (imported only with ``--scheduler local``:
it needs Dask distributed, ``pamrig[cluster]``)."""

from __future__ import annotations

import signal
import threading

from distributed.diagnostics.plugin import WorkerPlugin


class IgnoreCtrlC(WorkerPlugin):
    """A local cluster's worker ignores SIGINT: the terminal sends Ctrl-C to every process of
    the sweep, and the sweep itself ends the workers' runs and closes them
    (:meth:`pamrig.executors.DaskExecutor.close`). The workers the cluster starts with already
    ignore it (:func:`pamrig.interrupts.unseen_by_children`); this also covers a worker the
    cluster starts later, in place of one that died."""

    name = "pamrig-ignore-ctrl-c"

    def setup(self, worker) -> None:
        if threading.current_thread() is threading.main_thread():   # a worker process's event loop
            signal.signal(signal.SIGINT, signal.SIG_IGN)
