"""Local process pools: workers start from a clean server process, never by forking the caller.

Like :mod:`fulcrum_analysis._atomic` this module is below every layer and imports nothing of the
package, so that sim, report and cli can all use it (sim may not import report).
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing

__all__ = ["local_process_pool"]


def local_process_pool(workers: int) -> cf.ProcessPoolExecutor:
    """A process pool whose workers start from a clean server process (``forkserver``).

    Forking the calling process directly would copy whatever threads it runs at that moment
    (the demo runs the control study in a thread beside the pool, the command line's progress bar
    has its refresh thread, a notebook has its own), and a lock held by one of them stays held
    forever in the child.

    Parameters
    ----------
    workers : int
        Number of worker processes (>= 1).
    """
    return cf.ProcessPoolExecutor(
        max_workers=workers, mp_context=multiprocessing.get_context("forkserver")
    )
