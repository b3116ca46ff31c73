"""``trusted=True``: the core skips its checks of a Session's arrays, never a computation.

The analysis checks a session's arrays once, where the :class:`Session` is built, and calls the
core functions with ``trusted=True`` (issue 23). These tests hold the two halves of that
contract: on arrays that pass the checks, a trusted call returns the same bits as a checked one
(the axes off unit by up to the Session's tolerance, so that skipping their normalisation would
show); and the analysis calls no check of a per-sample array.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import fields, is_dataclass
from typing import Any

import numpy as np
import pytest

from fulcrum_analysis.analysis import analyze_session
from fulcrum_analysis.core import accuracy, checks, crossval, fulcrum, holds, moving
from fulcrum_analysis.report.patient import PatientOptions, result_from_session
from fulcrum_analysis.session import AXIS_NORM_TOLERANCE, Session
from tests._report_sessions import make_session


def _session_off_unit(seed: int = 3, n: int = 3000) -> Session:
    """A report session whose axes are off unit length by up to half the Session's tolerance."""
    s = make_session(f"p-{seed}", seed=seed, n=n)
    scale = 1.0 + 0.5 * AXIS_NORM_TOLERANCE * np.sin(np.arange(s.n_samples))
    return Session(
        s.stamp_ns, s.wrist_mm, s.axis * scale[:, None], s.tip_mm, s.events, dict(s.metadata)
    )


def _same_bits(a: Any, b: Any) -> bool:
    """Whether two results (arrays, numbers, dataclasses of them, tuples) hold the same bits."""
    if is_dataclass(a) and not isinstance(a, type):
        return type(a) is type(b) and all(
            _same_bits(getattr(a, f.name), getattr(b, f.name)) for f in fields(a)
        )
    if isinstance(a, tuple):
        return len(a) == len(b) and all(_same_bits(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, np.ndarray | float | np.floating):
        x, y = np.asarray(a), np.asarray(b)
        return x.dtype == y.dtype and x.shape == y.shape and x.tobytes() == y.tobytes()
    return bool(a == b)


def _calls(s: Session) -> dict[str, Callable[[bool], Any]]:
    """Every core function the analysis calls with ``trusted``, on the session's arrays."""
    t, w, u, tip = s.t_s, s.wrist_mm, s.axis, s.tip_mm
    a = fulcrum.fit_fulcrum(w, u).fulcrum_mm
    idx = s.event_indices()
    length = np.linalg.norm(tip[idx] - w[idx], axis=1)
    cov = fulcrum.fit_fulcrum(w, u).cov_serial_mm2
    return {
        "fit_fulcrum": lambda tr: fulcrum.fit_fulcrum(w, u, trusted=tr),
        "fit_fulcrum_robust": lambda tr: fulcrum.fit_fulcrum_robust(w, u, rng=1, trusted=tr),
        "detect_holds": lambda tr: holds.detect_holds(t, w, trusted=tr),
        "tip_errors": lambda tr: accuracy.tip_errors(w, tip, a, trusted=tr),
        "tip_errors per core": lambda tr: accuracy.tip_errors(
            w[idx], tip[idx], w[idx] + 150.0 * u[idx], length_mm=length, trusted=tr
        ),
        "fulcrum_jacobian": lambda tr: accuracy.fulcrum_jacobian(w[idx], a, length, trusted=tr),
        "predicted_tip_cov_mm2": lambda tr: accuracy.predicted_tip_cov_mm2(
            w[idx], a, length, cov, trusted=tr
        ),
        "leave_one_out_fulcrum": lambda tr: crossval.leave_one_out_fulcrum(
            t, w, u, s.event_t_s, exclude_s=20.0, trusted=tr
        ),
        "track_fulcrum": lambda tr: moving.track_fulcrum(t, w, u, window_s=60.0, trusted=tr),
    }


@pytest.mark.parametrize("name", list(_calls(_session_off_unit(n=600))))
def test_a_trusted_call_gives_the_checked_calls_bits(name: str) -> None:
    s = _session_off_unit()
    assert np.abs(np.linalg.norm(s.axis, axis=1) - 1.0).max() > 0.1 * AXIS_NORM_TOLERANCE
    call = _calls(s)[name]
    assert _same_bits(call(True), call(False))


def test_the_estimators_fit_a_sessions_lines_with_the_checked_fits_bits() -> None:
    s = _session_off_unit()
    for entry in fulcrum.FULCRUM_ESTIMATORS.values():
        assert entry.fit_trusted is not None
        got = entry.fit_session_lines(s.wrist_mm, s.axis, 2)
        assert _same_bits(got, entry.fit(s.wrist_mm, s.axis, 2))


def test_a_trusted_call_still_checks_what_is_not_a_sessions_array() -> None:
    s = _session_off_unit(n=600)
    with pytest.raises(ValueError, match=r"^max_condition: expected a number > 1, got 0.5$"):
        fulcrum.fit_fulcrum(s.wrist_mm, s.axis, max_condition=0.5, trusted=True)
    with pytest.raises(ValueError, match=r"^fulcrum_mm has shape \(2,\), expected \(3,\)$"):
        accuracy.tip_errors(s.wrist_mm, s.tip_mm, [1.0, 2.0], trusted=True)
    with pytest.raises(ValueError, match=r"^exclude_s: expected a number >= 0, got -1.0$"):
        crossval.leave_one_out_fulcrum(
            s.t_s, s.wrist_mm, s.axis, s.event_t_s, exclude_s=-1.0, trusted=True
        )


def test_the_checked_call_refuses_what_a_trusted_one_is_not_given() -> None:
    # the default is unchanged: a NaN, a zero axis, unordered times are refused as before
    s = _session_off_unit(n=600)
    bad = np.array(s.wrist_mm)
    bad[7] = np.nan
    with pytest.raises(ValueError, match=r"^wrist_mm is not finite \(NaN or Inf\) at row 7 "):
        fulcrum.fit_fulcrum(bad, s.axis)
    zero = np.array(s.axis)
    zero[3] = 0.0
    with pytest.raises(ValueError, match=r"^axis has a zero-length direction at row 3 "):
        crossval.leave_one_out_fulcrum(s.t_s, s.wrist_mm, zero, s.event_t_s)
    with pytest.raises(ValueError, match=r"^t_s is not strictly increasing at sample 1$"):
        moving.track_fulcrum(s.t_s[::-1], s.wrist_mm, s.axis, window_s=10.0)


def test_the_analysis_checks_no_per_sample_array_again(monkeypatch: pytest.MonkeyPatch) -> None:
    """The Session checked them: the analysis (every definition, the robust fit, the tracker)
    checks none of its wrists, axes, tips or times again; what it checks is its own (A, the
    cores' times, the lengths it derived)."""
    checked: list[str] = []
    for name in ("points", "times", "unit_axes", "finite", "vector3"):
        real = getattr(checks, name)

        def spy(label: str, *args: Any, real: Callable[..., Any] = real, **kw: Any) -> Any:
            if not kw.get("trusted"):  # a trusted call checks nothing
                checked.append(label)
            return real(label, *args, **kw)

        monkeypatch.setattr(checks, name, spy)
    s = _session_off_unit(n=3000)
    for kwargs in ({}, {"estimator": "robust"}, {"fulcrum_from": "cross", "window_s": 60.0}):
        analyze_session(s, **kwargs)  # type: ignore[arg-type]
    result_from_session(s, PatientOptions(), file_name="s.mcap")  # the report's, tracker too
    assert checked  # the spies are called: the checks of A and the cores remain
    assert set(checked) <= {"fulcrum_mm", "event_t_s", "length_mm", "fulcrum_cov_mm2"}
    before = len(checked)
    fulcrum.fit_fulcrum(s.wrist_mm, s.axis)  # a direct caller's arrays are checked
    assert {"wrist_mm", "axis"} <= set(checked[before:])
