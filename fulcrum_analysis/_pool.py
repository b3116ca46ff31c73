"""Local process pools: workers start from a clean server process, never by forking the caller,
and never outlive it.

Like :mod:`fulcrum_analysis._atomic` this module is below every layer and imports nothing of the
package, so that sim, report and cli can all use it (sim may not import report).
"""

from __future__ import annotations

import concurrent.futures as cf
import ctypes
import multiprocessing
import multiprocessing.connection
import os
import signal
import sys
import threading
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any, TypeVar

__all__ = [
    "SerialThreadExecutor",
    "in_background",
    "local_process_pool",
    "map_ordered",
    "shut_down_after",
    "stop_pool",
]

E = TypeVar("E", bound=cf.Executor)
T = TypeVar("T")

#: How often a worker's watchdog looks whether the process that made the pool is still there, s.
WATCH_PERIOD_S = 0.25
#: How long :func:`stop_pool` waits for the pool's manager thread once the workers are ended, s.
STOP_WAIT_S = 2.0

_PR_SET_PDEATHSIG = 1  # from <linux/prctl.h>
#: How the pool's server learns the caller's main module (:func:`_callers_main_told`).
_MAIN_ENV = "FULCRUM_ANALYSIS_POOL_MAIN"


def map_ordered(
    executor: cf.Executor,
    func: Callable[..., T],
    items: Sequence[Any],
    *args: Any,
    on_done: Callable[[int, int], None] | None = None,
    on_error: Callable[[Any, Exception], T] | None = None,
) -> list[T]:
    """``[func(item, *args) for item in items]`` through ``executor``, in order.

    The one map of the package over a cohort (sessions simulated, analysed, drawn, budgeted):
    every task is submitted at once, and ``on_done(done, len(items))`` is called as each one
    completes, in completion order. A task that raises (``func`` itself, or the executor: a
    worker that died, a result that could not be sent back) gives ``on_error(item, error)`` in
    its place when it is given, else the error is raised.
    """
    futures = {executor.submit(func, item, *args): k for k, item in enumerate(items)}
    out: list[Any] = [None] * len(items)
    for done, fut in enumerate(cf.as_completed(futures), start=1):
        k = futures[fut]
        try:
            out[k] = fut.result()
        except Exception as err:
            if on_error is None:
                raise
            out[k] = on_error(items[k], err)
        if on_done is not None:
            on_done(done, len(items))
    return out


def local_process_pool(workers: int) -> cf.ProcessPoolExecutor:
    """A process pool whose workers start from a clean server process (``forkserver``).

    Forking the calling process directly would copy whatever threads it runs at that moment
    (the demo runs the control study in a thread beside the pool, the command line's progress bar
    has its refresh thread, a notebook has its own), and a lock held by one of them stays held
    forever in the child.

    The workers end when the process that made the pool ends, however it ends (``kill -9``
    included), and they ignore Ctrl-C: the terminal sends SIGINT to every process of the
    foreground group, and an interrupt is the calling process's to handle (:func:`stop_pool`).
    The server process then ends by itself, once neither the caller nor a worker is left.

    Parameters
    ----------
    workers : int
        Number of worker processes (>= 1).
    """
    _start_server_deaf_to_ctrl_c()
    return cf.ProcessPoolExecutor(
        max_workers=workers,
        mp_context=multiprocessing.get_context("forkserver"),
        initializer=_end_with_parent,
    )


def _start_server_deaf_to_ctrl_c() -> None:
    """Start the forkserver (if it does not run yet) with SIGINT ignored.

    A worker is forked from the server, which hands it the SIGINT handler the server started
    with: Python's, so a Ctrl-C in the instant between a worker's birth and its initializer
    printed a ``KeyboardInterrupt`` traceback. A Python started with SIGINT ignored keeps it
    ignored (the signal mask, by contrast, is reset on the way), so the server is started so; a
    Ctrl-C in the few milliseconds of that start is lost. Handlers can be set from the main
    thread only; from another, the server starts as it is.
    """
    from multiprocessing import forkserver

    forkserver.set_forkserver_preload([__name__])  # takes effect when the server starts
    with _callers_main_told():
        if threading.current_thread() is not threading.main_thread():
            _ensure_running(forkserver)
            return
        old = signal.signal(signal.SIGINT, signal.SIG_IGN)
        try:
            _ensure_running(forkserver)
        finally:
            signal.signal(signal.SIGINT, old)


def _ensure_running(forkserver: Any) -> None:
    """``forkserver.ensure_running()``, and a one-line error when the server's Unix socket,
    made in the temporary folder, cannot be: its path is limited to about 100 bytes, and a long
    ``TMPDIR`` (a deep test folder, some cluster set-ups) leaves too few for the name."""
    try:
        forkserver.ensure_running()
    except OSError as err:
        if "AF_UNIX path too long" not in str(err):
            raise
        import tempfile

        # imported here: the server preloads this module, which imports nothing of the package
        from fulcrum_analysis.errors import InvalidInputError

        tmp = tempfile.gettempdir()
        raise InvalidInputError(
            f"cannot start the worker processes: the temporary folder {tmp} ({len(tmp)} "
            "characters) is too long a path for the socket that starts them; set TMPDIR to a "
            "shorter folder (such as /tmp)"
        ) from None


@contextmanager
def _callers_main_told() -> Iterator[None]:
    """Tell a server that starts in this block which main module the caller runs.

    multiprocessing prepares every worker by running the caller's main module again (as
    ``__mp_main__``), so that functions defined there can be unpickled; by default the forkserver
    runs it too, once, when it starts. A script that calls the toolkit at its top level, with no
    ``if __name__ == "__main__":`` guard, would then start the whole work again in the server and
    in every worker (a cohort simulated into the folder the caller holds locked: a
    ``BrokenProcessPool`` after a minute). The pools of this module only ever run the package's
    own functions, so their workers need nothing of the caller's main module: the server is
    started with this module as its only preload, and this module, imported there, marks the
    server's ``__main__`` as being the caller's (:func:`_adopt_callers_main`), which multiprocessing
    takes as "already prepared" for every worker forked from it.
    """
    from multiprocessing import spawn

    data = spawn.get_preparation_data("fulcrum-pool")
    if "init_main_from_name" in data:
        told = "name:" + data["init_main_from_name"]
    elif "init_main_from_path" in data:
        told = "path:" + data["init_main_from_path"]
    else:  # an interactive session or a notebook: nothing is run again
        yield
        return
    before = os.environ.get(_MAIN_ENV)
    os.environ[_MAIN_ENV] = told
    try:
        yield
    finally:
        if before is None:
            os.environ.pop(_MAIN_ENV, None)
        else:
            os.environ[_MAIN_ENV] = before


def _adopt_callers_main() -> None:
    """In the server started by :func:`_callers_main_told` (imported there as its preload):
    give its ``__main__`` the caller's main file or module name, so that multiprocessing does not
    run the caller's main module again in the workers. Anywhere else it does nothing."""
    told = os.environ.pop(_MAIN_ENV, None)  # popped: nothing started later inherits it
    if told is None:
        return
    main = sys.modules["__main__"]
    kind, _, value = told.partition(":")
    if kind == "path":
        main.__file__ = value
    elif kind == "name":
        from importlib.machinery import ModuleSpec

        main.__spec__ = ModuleSpec(value, None)


def stop_pool(pool: cf.Executor) -> None:
    """Shut ``pool`` down at once: cancel the queued work and terminate the workers.

    For an interrupt (Ctrl-C): ``shutdown(wait=True)`` would wait for the tasks that run, and
    the interpreter's exit handler for a queue that no worker reads any more. Any other executor
    is shut down without waiting.
    """
    # ProcessPoolExecutor's internals (CPython 3.11-3.13; 3.14 has terminate_workers())
    processes = list((getattr(pool, "_processes", None) or {}).values())
    queue = getattr(pool, "_call_queue", None)
    manager = getattr(pool, "_executor_manager_thread", None)
    if queue is not None:  # its feeder thread may be blocked on a pipe that no worker reads
        queue.cancel_join_thread()
    pool.shutdown(wait=False, cancel_futures=True)
    for process in processes:
        process.terminate()
    if manager is not None:
        # it sees the workers end and closes its pipes: waited for here, it is not woken at
        # exit through a closed pipe ("Exception ignored ... Bad file descriptor" on stderr)
        manager.join(timeout=STOP_WAIT_S)


@contextmanager
def shut_down_after(pool: E) -> Iterator[E]:
    """``with shut_down_after(pool):`` waits for the pool's work when the block succeeds, and
    stops the pool at once (:func:`stop_pool`) when it raises, Ctrl-C included."""
    try:
        yield pool
    except BaseException:
        stop_pool(pool)
        raise
    pool.shutdown(wait=True)


def in_background(fn: Callable[..., T], /, *args: Any) -> cf.Future[T]:
    """Run ``fn(*args)`` in a daemon thread of this process; its result comes as a future.

    Unlike a ``ThreadPoolExecutor``, whose threads the interpreter waits for at exit, an
    interrupt does not wait for the work to finish.
    """
    future: cf.Future[T] = cf.Future()

    def run() -> None:
        if future.set_running_or_notify_cancel():
            try:
                future.set_result(fn(*args))
            except BaseException as err:  # delivered through the future, as a pool would
                future.set_exception(err)

    threading.Thread(target=run, name=getattr(fn, "__name__", "work"), daemon=True).start()
    return future


class SerialThreadExecutor(cf.Executor):
    """Runs the tasks one at a time, each in a daemon thread of this process (``--workers 1``).

    A ``ThreadPoolExecutor`` would do the same, but the interpreter waits for its threads at exit:
    Ctrl-C would wait for the task that runs (a patient takes seconds to simulate).
    """

    def __init__(self) -> None:
        self._turn = threading.Lock()
        self._futures: list[cf.Future[Any]] = []
        self._cancelled = False

    def submit(self, fn: Callable[..., T], /, *args: Any, **kwargs: Any) -> cf.Future[T]:
        def one_at_a_time() -> T:
            with self._turn:
                if self._cancelled:
                    raise cf.CancelledError
                return fn(*args, **kwargs)

        future = in_background(one_at_a_time)
        self._futures.append(future)
        return future

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        self._cancelled |= cancel_futures
        if wait:
            cf.wait(self._futures)


def _end_with_parent() -> None:
    """Initializer of every worker: ignore Ctrl-C, and end when the pool's owner ends.

    Two mechanisms: on Linux the kernel kills the worker when its parent (the forkserver) dies
    (``PR_SET_PDEATHSIG``); everywhere a daemon thread waits on the owner's sentinel (a pipe the
    owner holds open until it dies) and checks that the parent is still the same.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    parent_pid = os.getppid()
    if sys.platform == "linux":
        try:
            ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
        except (OSError, AttributeError):  # no libc to call: the watchdog alone
            pass
    owner = multiprocessing.parent_process()
    sentinel = owner.sentinel if owner is not None else None
    threading.Thread(
        target=_watch, args=(sentinel, parent_pid), name="fulcrum-watchdog", daemon=True
    ).start()


def _watch(sentinel: int | None, parent_pid: int) -> None:
    while True:
        if sentinel is None:
            threading.Event().wait(WATCH_PERIOD_S)
        elif multiprocessing.connection.wait([sentinel], timeout=WATCH_PERIOD_S):
            os._exit(1)  # the owner is gone: nobody will read our result
        if os.getppid() != parent_pid:
            os._exit(1)


_adopt_callers_main()
