"""Shared numpydoc blocks of the docstrings, written once (after MNE-Python's ``docdict``).

A parameter that means the same thing in several functions (the wrist centres, the probe axes,
the fulcrum, ...) is described here, once, and a docstring names the block on a line of its own::

    @fill_doc
    def tip_errors(wrist_mm, tip_mm, fulcrum_mm):
        \"\"\"The lever-model tip errors.

        Parameters
        ----------
        %(wrist_mm)s
        %(tip_mm)s
        \"\"\"

:func:`fill_doc` puts the block in place of the key when the module is imported, each line
indented as the key's line is; a key that is not in :data:`docdict`, or a ``%(`` left anywhere
else in the docstring, is refused there and then. Only whole-line keys are blocks: any other
``%`` in a docstring ("95 %") is left alone.

A block is for what is the same everywhere it is used: a parameter whose shape, units or
conditions differ in one function keeps its own words there.
"""

from __future__ import annotations

import re
from typing import TypeVar

__all__ = ["docdict", "fill_doc"]

T = TypeVar("T")

#: Each shared block by key: the numpydoc entry (name, type, then its description indented by
#: four spaces), with no indentation of its own.
docdict: dict[str, str] = {}

# -- the geometry of a session's samples (mm and s) ----------------------------------------------
docdict["wrist_mm"] = """\
wrist_mm : (n, 3) array_like
    Wrist centre W of each sample (a point of its probe axis), mm."""
docdict["axis"] = """\
axis : (n, 3) array_like
    Probe axis u of each sample, from W toward the tip; normalised here (a zero-length axis is
    refused)."""
docdict["unit_axis"] = """\
axis : (n, 3) float
    Unit probe axis u of each sample, from W toward the tip."""
docdict["tip_mm"] = """\
tip_mm : (n, 3) array_like
    Measured tip T of each sample, mm."""
docdict["times_s"] = """\
t_s : (n,) array_like
    Sample times, s, strictly increasing."""
docdict["trusted"] = """\
trusted : bool
    The per-sample arrays given (wrist, axis, tip, times) are a
    :class:`~fulcrum_analysis.session.Session`'s, or rows of them, checked when it was built:
    skip their checks (shape, finiteness, zero-length axes, time order), not the computations
    (the axes are still normalised), so that the result is the same, bit for bit. The analysis
    calls so; arrays that would fail a check give an undefined result, not an error. Default
    False: check them (the other parameters are checked either way)."""
docdict["fulcrum_mm"] = """\
fulcrum_mm : (3,) array_like
    Fulcrum A, mm."""
docdict["length_mm"] = """\
length_mm : float or (n,) array_like
    Wrist-to-tip length L, mm: one for every sample, or one per sample."""
docdict["probe_length_mm"] = """\
probe_length_mm : float
    Wrist-to-tip length L, mm."""

# -- the choices of the analysis (their registries: core.fulcrum, core.definitions) -------------
docdict["estimator"] = """\
estimator : str
    The fulcrum estimator, a name of
    :data:`~fulcrum_analysis.core.fulcrum.FULCRUM_ESTIMATORS`: ``"lsq"``, closed-form least
    squares over all samples (the paper's); ``"robust"``, RANSAC + Tukey biweight, rejecting
    whole samples with a wrong pose."""
docdict["fulcrum_from"] = """\
fulcrum_from : str
    The primary fulcrum definition, a name of
    :data:`~fulcrum_analysis.core.definitions.DEFINITIONS`: the one that fills the analysis's
    ``fit``, ``errors`` and ``sites`` (every definition is computed)."""

# -- reading recordings --------------------------------------------------------------------------
docdict["topics"] = """\
topics : SessionTopics, optional
    Topic names (default: those of the session format; overrides ``options.topics``)."""
docdict["load_options"] = """\
options : LoadOptions, optional
    How to read the recording: pose from TF, probe axis, tip offset, sample time, patient id,
    probe length ... (default: the session format's)."""

# -- the estimators of J -------------------------------------------------------------------------
docdict["initial_j"] = """\
initial : (3, 3) float
    Starting J (typically the lever model's)."""

# -- robot models --------------------------------------------------------------------------------
docdict["joint_q"] = """\
q : (n, m) array_like
    Joint coordinates of every sample, one column per moving joint of the chain in its order
    (``joint_names``): rad for revolute and continuous joints, mm for prismatic ones."""

#: A key on a line of its own (its indentation kept); and any key at all, to find one left over.
_KEY_LINE = re.compile(r"^([ \t]*)%\((\w+)\)s[ \t]*$", re.MULTILINE)
_ANY_KEY = re.compile(r"%\(")


def _indented(block: str, indent: str) -> str:
    return "\n".join(indent + line if line else line for line in block.splitlines())


def fill_doc(obj: T) -> T:
    """Fill the ``%(key)s`` lines of ``obj``'s docstring with the blocks of :data:`docdict`.

    Returns ``obj`` (a function, a class, a class or static method), its docstring filled in
    place; an object without a docstring (``python -OO``) is returned as it is.

    Raises
    ------
    ValueError
        A key that :data:`docdict` does not have, or a ``%(`` that is not a key on a line of its
        own.
    """
    if isinstance(obj, (classmethod, staticmethod)):  # the function's docstring is the one shown
        fill_doc(obj.__func__)
        return obj
    doc = getattr(obj, "__doc__", None)
    if not doc:
        return obj
    where = getattr(obj, "__qualname__", repr(obj))

    def block(match: re.Match[str]) -> str:
        indent, key = match.group(1), match.group(2)
        if key not in docdict:
            raise ValueError(
                f"{where}: the docstring names %({key})s, which is not a block of "
                f"fulcrum_analysis._docs.docdict (one of {', '.join(sorted(docdict))})"
            )
        return _indented(docdict[key], indent)

    filled = _KEY_LINE.sub(block, doc)
    if _ANY_KEY.search(filled):
        raise ValueError(f"{where}: the docstring has a '%(' that is not a %(key)s line of its own")
    obj.__doc__ = filled
    return obj
