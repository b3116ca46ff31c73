"""Benchmark of the fulcrum fits (issue 3).

Run: ``python benchmarks/bench_fulcrum.py [--lines 1000000] [--window 2000] [--refit 2000]``

(a) The closed-form least-squares fulcrum (:func:`fulcrum_analysis.core.fulcrum.fit_fulcrum`)
    against ``scipy.optimize.least_squares`` minimising the same objective (the perpendicular
    offset vectors ``P_i (A - W_i)`` of every line, analytic Jacobian) on the same N lines: both
    times, their ratio, and the largest difference of the two answers (must be < 1e-6 mm).
(b) The O(n) moving-fulcrum tracker (:func:`fulcrum_analysis.core.moving.track_fulcrum`, a
    window of W samples ending at every sample) against refitting every window with
    ``fit_fulcrum``. Refitting all N - W + 1 windows would take minutes, so a random subsample
    of windows is refitted, timed, checked against the tracker (< 1e-6 mm), and the time per
    window is extrapolated to all windows; the output says so. A second baseline refits with the
    bare normal equations (no argument checks), the fastest a per-window refit can be in numpy.

Peak memory is measured by tracemalloc in separate runs (so that tracing does not slow the
timed runs), and the process's peak RSS is printed at the end.
"""

from __future__ import annotations

import argparse
import resource
import sys
import time
import tracemalloc
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from scipy.optimize import least_squares

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fulcrum_analysis.core.fulcrum import fit_fulcrum
from fulcrum_analysis.core.moving import track_fulcrum


def make_lines(n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """N probe axes through a slowly drifting fulcrum, 500 Hz, 0.5 mm noise, far from the origin."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / 500.0
    fulcrum = np.array([350.0, 800.0, -120.0]) + np.stack(
        [10 * np.sin(t / 200), 5 * np.cos(t / 300), 0.01 * t], axis=1
    )
    axis = rng.normal(size=(n, 3)) * 0.12 + np.array([0.0, 1.0, 0.0])
    axis /= np.linalg.norm(axis, axis=1)[:, None]
    wrist = fulcrum - axis * rng.uniform(150, 300, size=(n, 1)) + rng.normal(0, 0.5, (n, 3))
    return t, wrist, axis


def timed(func: Callable[[], Any], repeat: int = 3) -> tuple[float, Any]:
    best, out = np.inf, None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = func()
        best = min(best, time.perf_counter() - t0)
    return best, out


def peak_mib(func: Callable[[], Any]) -> float:
    tracemalloc.start()
    tracemalloc.reset_peak()
    func()
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return peak / 2**20


def scipy_fit(wrist: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """least_squares on the 3n components of the offset vectors P_i (A - W_i)."""
    proj = np.eye(3)[None] - axis[:, :, None] * axis[:, None, :]  # (n, 3, 3)
    jac = proj.reshape(-1, 3)

    def resid(a: np.ndarray) -> np.ndarray:
        r = a - wrist
        return (r - axis * np.einsum("ij,ij->i", axis, r)[:, None]).reshape(-1)

    sol = least_squares(
        resid,
        wrist.mean(axis=0),
        jac=lambda a: jac,
        method="trf",
        ftol=1e-15,
        xtol=1e-15,
        gtol=1e-15,
    )
    return np.asarray(sol.x)


def bare_refit(wrist: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """The normal equations of one window, with no checks (fastest per-window baseline)."""
    ref = wrist[0]
    d = wrist - ref
    s = wrist.shape[0] * np.eye(3) - axis.T @ axis
    b = d.sum(axis=0) - axis.T @ np.einsum("ij,ij->i", axis, d)
    return ref + np.linalg.solve(s, b)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lines", type=int, default=1_000_000, help="samples (lines)")
    ap.add_argument("--window", type=int, default=2000, help="moving window, samples")
    ap.add_argument("--refit", type=int, default=2000, help="windows refitted for (b)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    n, win = args.lines, args.window
    t, wrist, axis = make_lines(n, args.seed)
    print(f"{n:,} lines (500 Hz, 0.5 mm noise), numpy {np.__version__}")

    # (a) closed form vs scipy.optimize.least_squares ------------------------------------------
    t_cf, fit = timed(lambda: fit_fulcrum(wrist, axis))
    t_sp, a_sp = timed(lambda: scipy_fit(wrist, axis), repeat=1)
    diff = float(np.abs(fit.fulcrum_mm - a_sp).max())
    print("\n(a) least-squares fulcrum of all lines")
    print(f"  closed form fit_fulcrum          {t_cf * 1e3:9.1f} ms   A = {fit.fulcrum_mm}")
    print(f"  scipy.optimize.least_squares     {t_sp * 1e3:9.1f} ms   A = {a_sp}")
    print(f"  speed ratio                      {t_sp / t_cf:9.1f} x")
    print(
        f"  max |difference|                 {diff:9.2e} mm (must be < 1e-6: "
        f"{'ok' if diff < 1e-6 else 'FAILED'})"
    )
    print(
        f"  peak traced memory: fit_fulcrum {peak_mib(lambda: fit_fulcrum(wrist, axis)):.0f} MiB,"
        f" least_squares {peak_mib(lambda: scipy_fit(wrist, axis)):.0f} MiB "
        f"(inputs {2 * wrist.nbytes / 2**20:.0f} MiB)"
    )

    # (b) O(n) tracker vs refitting every window -----------------------------------------------
    t_tr, traj = timed(lambda: track_fulcrum(t, wrist, axis, window_n=win), repeat=2)
    rng = np.random.default_rng(args.seed + 1)
    picks = rng.choice(traj.m, size=min(args.refit, traj.m), replace=False)
    slices = [slice(int(traj.end_index[k]) - win + 1, int(traj.end_index[k]) + 1) for k in picks]
    t0 = time.perf_counter()
    refits = [fit_fulcrum(wrist[sl], axis[sl]).fulcrum_mm for sl in slices]
    t_refit = (time.perf_counter() - t0) / len(slices)
    t0 = time.perf_counter()
    for sl in slices:
        bare_refit(wrist[sl], axis[sl])
    t_bare = (time.perf_counter() - t0) / len(slices)
    worst = float(np.abs(np.array(refits) - traj.fulcrum_mm[picks]).max())
    est = t_refit * traj.m
    est_bare = t_bare * traj.m
    print(
        f"\n(b) moving fulcrum, {win:,}-sample window ending at every sample ({traj.m:,} windows)"
    )
    print(f"  O(n) track_fulcrum               {t_tr:9.2f} s")
    print(
        f"  refit with fit_fulcrum           {est:9.1f} s  EXTRAPOLATED from {len(slices):,} "
        f"random windows ({t_refit * 1e6:.0f} us each)"
    )
    print(
        f"  refit, bare normal equations     {est_bare:9.1f} s  EXTRAPOLATED "
        f"({t_bare * 1e6:.0f} us each)"
    )
    print(
        f"  speed ratio vs fit_fulcrum       {est / t_tr:9.1f} x  (target >= 50x: "
        f"{'ok' if est / t_tr >= 50 else 'MISSED'})"
    )
    print(f"  speed ratio vs bare refit        {est_bare / t_tr:9.1f} x")
    print(
        f"  max |tracker - refit| over the sampled windows {worst:.2e} mm (must be < 1e-6: "
        f"{'ok' if worst < 1e-6 else 'FAILED'})"
    )
    print(
        f"  fulcrum sideways travel {traj.lateral_travel_mm:.1f} mm, span "
        f"{traj.lateral_span_mm:.1f} mm; along the axis span {traj.axial_span_mm:.1f} mm"
    )
    del traj
    mib = peak_mib(lambda: track_fulcrum(t, wrist, axis, window_n=win))
    out_mib = traj_bytes(n - win + 1) / 2**20
    print(
        f"  peak traced memory of track_fulcrum {mib:.0f} MiB "
        f"(its output arrays alone {out_mib:.0f} MiB)"
    )
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"\npeak RSS of this process {rss:.0f} MiB")


def traj_bytes(m: int) -> int:
    """Bytes of a FulcrumTrajectory's arrays for m windows."""
    # as before, plus cov_serial (9), lag-1 rho and n_eff (1 each)
    return m * 8 * (3 + 9 + 9 + 1 + 1 + 1 + 1 + 1 + 1 + 1) + m * 8 * 2 + m


if __name__ == "__main__":
    main()
