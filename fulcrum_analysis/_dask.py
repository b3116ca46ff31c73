"""A Dask distributed cluster as a :class:`concurrent.futures.Executor` (``--scheduler ADDRESS``).

The cohort code maps one function over sessions through an executor (docs/design/layers.md); this is
the executor for a cluster: one ``dask scheduler`` and ``dask worker`` processes on any number of
machines. ``distributed`` is an optional dependency (``pip install 'fulcrum-analysis[dask]'``),
imported only here and only when a scheduler is asked for.

Like :mod:`fulcrum_analysis._pool`, this module sits below every layer, so that sim, report and
cli can all use it.
"""

from __future__ import annotations

import concurrent.futures as cf
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any, TypeVar

from fulcrum_analysis.errors import InvalidInputError

__all__ = ["CONNECT_TIMEOUT_S", "ClusterExecutor", "cluster_executor"]

T = TypeVar("T")

#: How long to wait for the scheduler to answer, s.
CONNECT_TIMEOUT_S = 10.0
#: How long closing the connection may take (after Ctrl-C too), s.
CLOSE_TIMEOUT_S = 2.0


class ClusterExecutor(cf.Executor):
    """The tasks of a ``distributed.Client``, as :class:`concurrent.futures.Future` objects.

    ``Client.get_executor()`` with two differences: tasks are never deduplicated (``pure=False``:
    a file read twice may have changed in between), and ``shutdown`` takes ``cancel_futures``
    as every executor of the standard library does (an interrupt cancels the cluster's tasks).
    """

    def __init__(self, client: Any) -> None:
        self.client = client
        self._inner = client.get_executor(pure=False)

    def submit(self, fn: Callable[..., T], /, *args: Any, **kwargs: Any) -> cf.Future[T]:
        future: cf.Future[T] = self._inner.submit(fn, *args, **kwargs)
        return future

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        self._inner.shutdown(wait=wait and not cancel_futures)


def _ask_identity(address: str, timeout_s: float) -> None:
    """Raise :class:`InvalidInputError` unless a Dask scheduler at ``address`` answers an
    ``identity`` request within ``timeout_s``.

    ``Client(timeout=...)`` bounds the connection but not the handshake after it: a port that
    accepts and never answers held it for ever, and a malformed address left a half-made
    client whose ``__del__`` printed a traceback at exit. Asked first, on a thread of its own
    (its own event loop, whatever loop the caller runs), neither reaches ``Client``.
    """
    import asyncio

    from distributed.comm import connect

    async def ask() -> Any:
        comm = await connect(address, timeout=timeout_s)
        try:
            await comm.write({"op": "identity", "reply": True})
            return await comm.read()
        finally:
            comm.abort()

    def run() -> Any:
        # a second longer than connect's own: a refused connection says so itself
        return asyncio.run(asyncio.wait_for(ask(), timeout_s + 1))

    with cf.ThreadPoolExecutor(1) as pool:
        try:
            reply = pool.submit(run).result()
        except TimeoutError:
            raise InvalidInputError(
                f"{address}: nothing there answered as a Dask scheduler within "
                f"{timeout_s:g} s; start one with `dask scheduler` and give its tcp://host:port"
            ) from None
        except Exception as err:  # OSError, ValueError, distributed's CommClosedError, ...
            raise InvalidInputError(
                f"{address}: no Dask scheduler answers there ({type(err).__name__}: {err}); "
                "start one with `dask scheduler` and give its tcp://host:port"
            ) from None
    kind = reply.get("type") if isinstance(reply, dict) else None
    if kind != "Scheduler":
        raise InvalidInputError(
            f"{address}: answers as a Dask {kind or 'peer'}, not a scheduler; give the "
            "scheduler's tcp://host:port (`dask scheduler` prints it)"
        )


@contextmanager
def cluster_executor(address: str) -> Iterator[ClusterExecutor]:
    """Connect to the Dask scheduler at ``address`` (``tcp://host:8786``) for the block.

    The connection is closed at the end, within :data:`CLOSE_TIMEOUT_S` even after Ctrl-C; the
    cluster itself (scheduler and workers) is the user's and stays up.

    Raises
    ------
    InvalidInputError
        If ``distributed`` is not installed, or no scheduler answers at ``address`` within
        :data:`CONNECT_TIMEOUT_S`.
    """
    try:
        from distributed import Client
    except ImportError:
        raise InvalidInputError(
            f"{address}: --scheduler needs Dask distributed: pip install 'fulcrum-analysis[dask]'"
        ) from None
    _ask_identity(address, CONNECT_TIMEOUT_S)
    try:
        client = Client(address, timeout=CONNECT_TIMEOUT_S, set_as_default=False)
    except (OSError, TimeoutError, ValueError) as err:
        raise InvalidInputError(
            f"{address}: no Dask scheduler answers there ({type(err).__name__}: {err}); start "
            "one with `dask scheduler` and give its tcp://host:port"
        ) from None
    try:
        yield ClusterExecutor(client)
    finally:
        client.close(timeout=CLOSE_TIMEOUT_S)
