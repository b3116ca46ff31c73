"""The links of a written report's ``index.html`` (issue 25 §5: to files the report wrote)."""

from __future__ import annotations

from html.parser import HTMLParser
from pathlib import Path


class _Links(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.hrefs: list[str] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        href = dict(attrs).get("href")
        if tag == "a" and href and not href.startswith("#"):
            self.hrefs.append(href)


def file_links(index_html: Path) -> list[str]:
    """Every ``<a href>`` of the page that is not an anchor in it, in page order."""
    parser = _Links()
    parser.feed(index_html.read_text(encoding="utf-8"))
    return parser.hrefs


def broken_links(index_html: Path) -> list[str]:
    """The links of the page to no file beside it (or out of the report's folder)."""
    root = index_html.parent.resolve()
    return [
        h
        for h in file_links(index_html)
        if not (root / h).resolve().is_relative_to(root) or not (root / h).is_file()
    ]
