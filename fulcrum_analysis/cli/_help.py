"""The help says ``FILE`` and ``--force``, not ``{file}``, ``--force <bool>`` or ``<list[Path]>``.

Recent typer writes every parameter's Python type in the help (``<bool>`` beside a flag,
``<list[Path]>`` beside a list argument, ``<Path>``) and a required argument as ``{file}``. The
help of this command line names an argument in capitals (its metavar, else its name), the
value of an option by its metavar (``FILE``, ``S|off``), its choices or its type in capitals,
and a flag by its name alone. Applied once, when :mod:`fulcrum_analysis.cli._app` is imported.
"""

from __future__ import annotations

from typing import Any

import typer.core

__all__ = ["plain_help"]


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
