"""Shared docstring blocks written once (issue 24): ``fulcrum_analysis._docs.docdict`` and
``fill_doc``. Every docstring of the package that names a block has it filled in when its
module is imported (no ``%(key)s`` is left, the block's words are there), every block is used,
and ``fill_doc`` refuses a key it does not have.
"""

from __future__ import annotations

import ast
import importlib
import inspect
import re
from pathlib import Path
from typing import Any

import pytest

from fulcrum_analysis._docs import docdict, fill_doc

PACKAGE = Path(__file__).resolve().parents[1] / "fulcrum_analysis"
KEY = re.compile(r"%\((\w+)\)s")


def _named_blocks() -> list[tuple[str, str, list[str]]]:
    """(module, qualified name, keys) of every function or class whose docstring, in the
    source, names a block."""
    found = []
    for path in sorted(PACKAGE.rglob("*.py")):
        if path.name == "_docs.py":  # its own docstring shows a key as an example
            continue
        module = ".".join(path.relative_to(PACKAGE.parent).with_suffix("").parts)

        def walk(node: ast.AST, prefix: str, module: str = module) -> None:
            for child in ast.iter_child_nodes(node):
                if isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
                    name = f"{prefix}{child.name}"
                    doc = ast.get_docstring(child, clean=False) or ""
                    keys = KEY.findall(doc)
                    if keys:
                        found.append((module, name, keys))
                    walk(child, f"{name}.")

        walk(ast.parse(path.read_text(encoding="utf-8")), "")
    return found


NAMED = _named_blocks()


def _resolve(module: str, qualname: str) -> Any:
    obj: Any = importlib.import_module(module)
    for part in qualname.split("."):
        obj = inspect.getattr_static(obj, part) if inspect.isclass(obj) else getattr(obj, part)
    return obj.__func__ if isinstance(obj, classmethod | staticmethod) else obj


def test_the_blocks_are_used_in_the_package() -> None:
    assert len(NAMED) >= 20
    used = {key for _, _, keys in NAMED for key in keys}
    assert sorted(set(docdict) - used) == []  # no block is written for nothing
    # the wrist centres, the probe axes ...: each written once and used many times
    counts = {key: sum(keys.count(key) for _, _, keys in NAMED) for key in docdict}
    assert counts["wrist_mm"] >= 8 and counts["axis"] >= 3


@pytest.mark.parametrize(
    ("module", "qualname", "keys"), NAMED, ids=[f"{m}.{q}" for m, q, _ in NAMED]
)
def test_every_named_block_is_filled_in(module: str, qualname: str, keys: list[str]) -> None:
    doc = _resolve(module, qualname).__doc__
    assert "%(" not in doc, f"{module}.{qualname} is not decorated with fill_doc"
    for key in keys:
        assert docdict[key] in inspect.cleandoc(doc)


def test_a_filled_block_is_indented_as_its_key() -> None:
    class Holder:
        @fill_doc
        def method(self) -> None:
            """Something.

            Parameters
            ----------
            %(axis)s
            """

    doc = inspect.getdoc(Holder.method) or ""
    assert docdict["axis"] in doc
    assert doc.split("----------\n")[1].startswith("axis : (n, 3) array_like\n    Probe axis")


def test_fill_doc_refuses_a_key_it_does_not_have() -> None:
    def f() -> None:
        """Parameters
        ----------
        %(wrist_position)s
        """

    with pytest.raises(ValueError, match=r"names %\(wrist_position\)s, which is not a block"):
        fill_doc(f)

    def g() -> None:
        """A key within a line, %(axis)s, is not a block."""

    with pytest.raises(ValueError, match=r"a '%\(' that is not a %\(key\)s line of its own"):
        fill_doc(g)


def test_fill_doc_leaves_other_percent_signs_and_missing_docstrings_alone() -> None:
    def f() -> None:
        """A 95 % interval; 50 %s of the cores."""

    def g() -> None:
        pass

    assert fill_doc(f).__doc__ == "A 95 % interval; 50 %s of the cores."
    assert fill_doc(g).__doc__ is None
