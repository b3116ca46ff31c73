"""The help says ``FILE`` and ``--force``, not ``{file}``, ``--force <bool>`` or ``<list[Path]>``.

Recent typer writes every parameter's Python type in the help (``<bool>`` beside a flag,
``<list[Path]>`` beside a list argument, ``<Path>``) and a required argument as ``{file}``. The
help of this command line names an argument in capitals (its metavar, else its name), the
value of an option by its metavar (``FILE``, ``S|off``), its choices or its type in capitals,
and a flag by its name alone. Applied once, when :mod:`fulcrum_analysis.cli._app` is imported.

A command's docstring is wrapped at the source's width; typer (0.29) keeps its single line breaks
after the first paragraph, so at 80 columns a paragraph came out as lines cut short where the
source broke them. :func:`reflow_help` makes each paragraph one line before typer wraps it.
"""

from __future__ import annotations

import inspect
from typing import Any

import typer
import typer.core

__all__ = ["plain_help", "reflow_help"]


#: Python type names as the help shows them.
_TYPES = {"str": "TEXT", "int": "INTEGER", "float": "FLOAT", "Path": "PATH", "path": "PATH"}


def _argument_name(self: Any) -> str:
    name = str(self.metavar or self.name).upper()
    return name + "..." if self.nargs != 1 else name


def _option_type(self: Any, ctx: Any) -> str | None:
    if self.is_flag or self.count:
        return None
    if self.metavar is not None:
        return str(self.metavar)
    shown = str(self.display_type(ctx)).strip("<>")  # choices stay as typed: lsq|robust
    shown = _TYPES.get(shown, shown)
    return shown + "..." if self.nargs != 1 else shown


def plain_help() -> None:
    """Patch typer's help rendering as described above (a no-op on a typer without it)."""
    arg, opt = typer.core.TyperArgument, typer.core.TyperOption
    if hasattr(arg, "_usage_display_name"):
        arg._usage_display_name = _argument_name  # type: ignore[method-assign]
        arg._rich_display_name = _argument_name  # type: ignore[method-assign]
    if hasattr(arg, "display_type_rich"):
        arg.display_type_rich = lambda self, ctx: None  # type: ignore[method-assign]
    if hasattr(opt, "display_type_rich") and hasattr(opt, "display_type"):
        opt.display_type_rich = _option_type  # type: ignore[method-assign]


def _reflow(doc: str) -> str:
    """``doc`` (a docstring) with each paragraph on one line; a paragraph that starts with
    ``\\b`` (click's "do not rewrap") is kept as written."""
    paragraphs = inspect.cleandoc(doc).split("\n\n")
    return "\n\n".join(p if p.startswith("\b") else " ".join(p.split()) for p in paragraphs)


def reflow_help(app: typer.Typer) -> None:
    """Give every command of ``app`` (and of its sub-apps) its docstring reflowed as its help,
    unless it was given a help of its own."""
    for command in app.registered_commands:
        if command.help is None and command.callback is not None and command.callback.__doc__:
            command.help = _reflow(command.callback.__doc__)
    for group in app.registered_groups:
        if group.typer_instance is not None:
            reflow_help(group.typer_instance)
