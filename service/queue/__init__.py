"""The queue of distributed mode: Dramatiq on Redis carries one message per job to the `meshbake worker`
processes, and a reconciler keeps the messages in step with the job table, which stays the source of truth.

Nothing here is imported in embedded mode (MESHBAKE_QUEUE unset): there the workers claim queued rows directly.
"""
from __future__ import annotations


def make_queue(config):
    """The Dramatiq queue for MESHBAKE_QUEUE, or None in embedded mode."""
    if not config.distributed:
        return None
    from .broker import DramatiqQueue

    return DramatiqQueue(config)
