"""Set-up of the worker processes of the campaign's LocalCluster (a Dask worker preload).

**Ctrl-C.** In a terminal it reaches every process of the command's process group, the workers too:
each then ended with a ``KeyboardInterrupt`` traceback of its own, printed under the
campaign's message. The command itself handles Ctrl-C (it cancels what is left, keeps every
finished case and stops the cluster, whose nannies stop the workers), so the LocalCluster's
workers ignore it (a SIGINT between a worker's fork and this set-up can still end it with a
traceback). Workers of an external ``--scheduler`` cluster are not touched.

**A heartbeat racing the scheduler's close.** When the command closes the cluster, a worker's
heartbeat can still be on its way to the scheduler that just closed; Dask then logs "Failed to
communicate with scheduler during heartbeat" with a ``CommClosedError`` traceback
(dask/distributed#7105, open). The local scheduler closes only when the command ends the campaign,
so that record says nothing the user can act on: :class:`SchedulerGone` drops it (any other
heartbeat failure, and every other record, is kept).

**The fork server's safe path.** :func:`~orchestrator.campaigns.campaign.start_fork_server`
starts the server with ``PYTHONSAFEPATH=1`` (unless the user had set it), which its forked
workers inherit; they drop it again, so that an interpreter a case starts sees the user's
environment.
"""

from __future__ import annotations

import logging
import os
import signal

#: Set (to "1") in the fork server's environment when it was given ``PYTHONSAFEPATH`` for itself.
SAFE_PATH_ADDED = "AUH_FORMATION_FORK_SERVER_SAFE_PATH"


class SchedulerGone(logging.Filter):
    """Drops ``distributed.worker``'s heartbeat error whose cause is the scheduler's closed connection
    (see the module docstring)."""

    def filter(self, record: logging.LogRecord) -> bool:
        if not record.getMessage().startswith("Failed to communicate with scheduler during heartbeat"):
            return True
        from distributed.comm.core import CommClosedError

        return not (record.exc_info and isinstance(record.exc_info[1], CommClosedError))


def quiet_scheduler_gone(logger: logging.Logger | None = None) -> None:
    """:class:`SchedulerGone` on ``logger`` (default ``distributed.worker``), once."""
    logger = logger or logging.getLogger("distributed.worker")
    if not any(isinstance(f, SchedulerGone) for f in logger.filters):
        logger.addFilter(SchedulerGone())


def dask_setup(worker) -> None:
    """Called by Dask in each worker process at start (``distributed.worker.preload``), in its main thread."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    quiet_scheduler_gone()
    if os.environ.pop(SAFE_PATH_ADDED, None) == "1":
        os.environ.pop("PYTHONSAFEPATH", None)
