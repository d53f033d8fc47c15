"""Which process runs a job: the name written into the job row when a worker claims it."""

from __future__ import annotations

import os
import socket
import sys


def worker_name() -> str:
    # A process that has not imported distributed is no Dask worker (and importing it
    # here would cost the API's scoring process 1.5 s on its first submission).
    distributed = sys.modules.get("distributed")
    try:
        addr = distributed.get_worker().address if distributed is not None else socket.gethostname()
    except ValueError:
        addr = socket.gethostname()
    return f"{addr} pid {os.getpid()}"
