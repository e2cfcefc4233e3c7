"""Set-up of the worker processes of the campaign's LocalCluster (a Dask worker preload).

Ctrl-C in a terminal reaches every process of the command's process group, the workers too:
each then ended with a ``KeyboardInterrupt`` traceback of its own, printed under the
campaign's message. The command itself handles Ctrl-C (it cancels what is left, keeps every
finished case and stops the cluster, whose nannies stop the workers), so the LocalCluster's
workers ignore it. Workers of an external ``--scheduler`` cluster are not touched.
"""

from __future__ import annotations

import signal


def dask_setup(worker) -> None:
    """Called by Dask in each worker process at start (``distributed.worker.preload``), in its main thread."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
