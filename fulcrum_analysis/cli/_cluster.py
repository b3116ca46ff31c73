"""``--scheduler ADDRESS``: run a command's per-session work on a Dask distributed cluster."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Annotated

import typer

from fulcrum_analysis._pool import shut_down_after

__all__ = ["Scheduler", "on_cluster"]

Scheduler = Annotated[
    str | None,
    typer.Option(
        "--scheduler",
        metavar="ADDRESS",
        help="Run the sessions on a Dask distributed cluster instead of local processes: the "
        "address of its scheduler (tcp://host:8786; needs the dask extra). The files must be "
        "at the same path on every worker (a shared folder).",
        show_default=False,
    ),
]


@contextmanager
def on_cluster(scheduler: str | None, workers: int | None) -> Iterator[object | None]:
    """The cluster's executor for the block (``None`` without ``--scheduler``).

    On an error or Ctrl-C the cluster's tasks are cancelled and the connection closed at once;
    the cluster itself stays up.
    """
    if scheduler is None:
        yield None
        return
    if workers is not None:
        raise typer.BadParameter(
            "give --scheduler or --workers, not both (the cluster's workers run the sessions)",
            param_hint="--scheduler",
        )
    from fulcrum_analysis._dask import cluster_executor

    with cluster_executor(scheduler) as cluster, shut_down_after(cluster):
        yield cluster
