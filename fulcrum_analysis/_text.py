"""Text read from a file, made safe to show: the one sanitiser of the package.

A patient id, a topic name, a metadata value or a file name is data, and data can hold terminal
escape sequences (``ESC[2J`` clears the screen, OSC sequences retitle the window or forge links),
new lines (a second, forged line of output) or bidirectional overrides (``U+202E`` shows text
reversed). Every command that prints such text, and the report that shows it, passes it through
:func:`printable`. Below every layer: standard library only.
"""

from __future__ import annotations

import html
from collections.abc import Sequence

__all__ = ["printable", "summary_html", "summary_repr"]


def printable(text: object) -> str:
    """``str(text)`` on one line with every non-printable character escaped.

    Printable characters (letters of any script, digits, punctuation, spaces, backslashes) are
    kept as they are; the others (control characters such as ESC, CR, LF and tab, format
    characters such as the bidirectional overrides, separators other than the space, lone
    surrogates) become their Python escape (``\\x1b``, ``\\n``, ``\\u202e``). The result holds
    no control character, so it cannot move the cursor, recolour or retitle a terminal, nor
    start a new line.

    Parameters
    ----------
    text
        Usually a ``str`` read from a file; anything else is shown with ``str()``.

    Returns
    -------
    str
        ``text`` itself if every character is printable.
    """
    s = str(text)
    if s.isprintable():
        return s
    return "".join(
        ch if ch.isprintable() else ch.encode("unicode_escape", "backslashreplace").decode("ascii")
        for ch in s
    )


def summary_repr(name: str, rows: Sequence[tuple[str, object]]) -> str:
    """A one-line ``repr`` of a record: ``Name(key=value, ...)``, every value :func:`printable`.

    For the ``__repr__`` of large records (a session's arrays would be kilobytes of numbers).
    """
    return f"{name}(" + ", ".join(f"{k}={printable(v)}" for k, v in rows) + ")"


def summary_html(name: str, rows: Sequence[tuple[str, object]]) -> str:
    """The same as a small HTML table, for Jupyter's ``_repr_html_`` (every value escaped)."""
    body = "".join(
        f"<tr><th style='text-align:left'>{html.escape(k)}</th>"
        f"<td style='text-align:left'>{html.escape(printable(v))}</td></tr>"
        for k, v in rows
    )
    return f"<table><caption>{html.escape(name)}</caption>{body}</table>"
