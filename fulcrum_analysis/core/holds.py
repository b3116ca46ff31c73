"""Locked holds detected from the wrist's motion alone.

A free-wrist robot has two modes: *free* (the urologist moves the probe by hand) and *locked* (the
wrist is held still while a core is taken). The recording does not say which; the wrist does. In
locked mode the measured wrist moves only by its encoder noise; in free mode it moves with the
hand, and even when the hand pauses it carries the physiological tremor (6-12 Hz, about a tenth of
a millimetre). A hold is therefore a still stretch *without tremor*, and the rule has two tests,
each thresholded on what the recording's own noise gives:

1. **Noise level.** The encoder noise ``sigma_n`` (per coordinate, mm) is estimated from the second
   differences of the wrist, which white noise dominates at a recording's rate (a tremor of
   amplitude ``a`` at frequency ``f`` contributes ``a (2 pi f / rate)^2`` to them):
   ``sigma_n = median(|d2 W|) / 0.6745 / sqrt(6)`` over every coordinate, clipped to
   [:data:`MIN_NOISE_MM`, :data:`MAX_NOISE_MM`].
2. **Still samples.** At each sample, the mean wrist over the ``m`` samples before it and over the
   ``m`` samples from it on (a window of ``window_s`` each side) differ by a displacement ``d``;
   for a still wrist ``|d|^2 / (sigma_n^2 (1/m_l + 1/m_r))`` is chi-square with 3 degrees of
   freedom, and a sample is still where it stays below that law's ``1 - `` :data:`HOLD_P_MOVE`
   quantile. Averaging over the window is what lets a slow motion be seen through the noise, so
   the window grows with the noise: ``window_s = 1.5 s (nu / nu_0)^(2/7)``, ``nu = sigma_n
   sqrt(dt)`` the noise per root second and ``nu_0`` that of 0.5 mm at 150 Hz (clipped to
   [0.5, 3] s). The exponent balances the two ways an edge is missed (a longer window straddles
   the edge longer; a shorter one sees a minimum-jerk move begin later, its displacement growing
   as the cube of time); the constant was fitted on planted holds. Moving stretches shorter than
   the window are closed (one hold is not split by a noise spike); still runs shorter than
   ``min_hold_s`` are dropped.
3. **Tremor.** The wrist band-passed to :data:`TREMOR_BAND_HZ` has, in units of what the noise
   alone puts in that band, a mean power ``R`` of 1 in a hold and ``1 + s`` in free mode, ``s``
   the tremor's excess, measured on the recording's free (moving) samples. A still run is a hold
   when its ``R`` (its first and last :data:`TRIM_S` left out, where the tremor fades) is below
   ``1 + s/2``, half way between. The run's ``R`` has a sd of ``sqrt(2 / (6 B D))`` for a run of
   ``D`` s (``B`` the band's effective width, three coordinates), so a run shorter than
   ``min_resolvable_s = 2 z^2 / (6 B (s/2)^2)`` (``z`` = :data:`HOLD_Z`) cannot be told from a
   pause: it is left out of the holds (``unresolved_s`` counts it).

Where the free samples carry no tremor above the noise (a hand without tremor, a noisy encoder, a
recording too slow to see 12 Hz, or no free samples), a pause cannot be told from a lock:
``determined`` is False, ``reason`` says why in one line, and ``intervals_s`` are the still runs
(pauses and holds alike). On planted holds (``tests/test_core_holds.py``, ``python
benchmarks/holds_noise.py``) precision and recall are above 0.95 and the edges within 1 s at
0.05-0.5 mm of noise with the simulator's 0.1 mm tremor. Edges err both ways: a detected hold
starts late and ends early by up to about half a window where the move is quick or the tremor fades
(low noise), and starts early and ends late where the noise hides the slow start of a move (high
noise).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.signal import butter, sosfiltfilt, sosfreqz
from scipy.stats import chi2

from fulcrum_analysis._docs import fill_doc
from fulcrum_analysis.core import checks
from fulcrum_analysis.errors import InvalidInputError

__all__ = [
    "HOLD_P_MOVE",
    "HOLD_Z",
    "MAX_NOISE_MM",
    "MIN_HOLD_S",
    "MIN_NOISE_MM",
    "TREMOR_BAND_HZ",
    "TRIM_S",
    "Holds",
    "detect_holds",
    "hold_window_s",
]

#: A still wrist's chance, per sample, of a motion statistic above the still threshold.
HOLD_P_MOVE = 1e-4
#: Shortest run of still samples that counts as a hold, s.
MIN_HOLD_S = 2.0
#: Floor of the estimated encoder noise, mm (quantised or filtered encoders can read 0).
MIN_NOISE_MM = 1e-3
#: Ceiling of the estimated encoder noise, mm (larger second differences are motion).
MAX_NOISE_MM = 0.5
#: The physiological tremor's band, Hz.
TREMOR_BAND_HZ = (6.0, 12.0)
#: Left out at each end of a still run before its tremor is measured (the tremor's fade), s.
TRIM_S = 0.3
#: Standard deviations between a hold's tremor ratio and the threshold for a run to be resolved.
HOLD_Z = 3.0

#: ``median(|x|) / 0.6745`` is the sd of a Gaussian ``x``; a second difference of white noise of
#: sd s has sd ``s sqrt(6)``.
_MAD_TO_SD = 1.0 / 0.6744897501960817
#: The window at the reference noise per root second (0.5 mm at 150 Hz), s, and its range.
_WINDOW_REF_S, _NU_REF, _WINDOW_RANGE_S = 1.5, 0.5 / np.sqrt(150.0), (0.5, 3.0)


@dataclass(frozen=True, eq=False)
class Holds:
    """Locked holds of a session.

    Attributes
    ----------
    intervals_s : (k, 2) float64
        Start and end time of each hold, s (its first and last sample), in time order. When not
        ``determined``: every still run, pauses and holds alike.
    mask : (n,) bool
        True at samples inside one of ``intervals_s``.
    motion : (n,) float64
        The motion statistic of each sample (chi-square with 3 degrees of freedom where the wrist
        is still; see the module docstring), dimensionless.
    noise_mm : float
        Estimated encoder noise per coordinate ``sigma_n``, mm.
    motion_threshold : float
        A sample is still where ``motion`` is below it.
    tremor_free : float
        Mean tremor-band power of the free samples in units of the noise's (1: no tremor); NaN
        without free samples or tremor band.
    tremor_threshold : float
        A still run is a hold where its tremor-band power is below it (NaN if not determined).
    min_resolvable_s : float
        Shortest still run whose tremor tells a hold from a pause, s (inf if not determined).
    unresolved_s : float
        Summed duration of the still runs too short to tell, left out of the holds, s.
    determined : bool
        Whether pauses could be told from locks at all.
    reason : str or None
        Why not, in one line (None when determined).
    window_s, min_hold_s : float
        The rule's window (each side of a sample) and shortest hold, s.
    """

    intervals_s: npt.NDArray[np.float64]
    mask: npt.NDArray[np.bool_]
    motion: npt.NDArray[np.float64]
    noise_mm: float
    motion_threshold: float
    tremor_free: float
    tremor_threshold: float
    min_resolvable_s: float
    unresolved_s: float
    determined: bool
    reason: str | None
    window_s: float
    min_hold_s: float

    @property
    def n(self) -> int:
        """Number of holds."""
        return int(self.intervals_s.shape[0])

    @property
    def durations_s(self) -> npt.NDArray[np.float64]:
        """(k,) duration of each hold, s."""
        return np.asarray(self.intervals_s[:, 1] - self.intervals_s[:, 0], dtype=np.float64)

    def containing(self, t_s: npt.ArrayLike) -> npt.NDArray[np.intp]:
        """Index of the hold containing each time (ends included), -1 where none does.

        Parameters
        ----------
        t_s : (m,) array_like
            Times, s (compared in integer nanoseconds).

        Returns
        -------
        (m,) intp
        """
        t = checks.to_ns(np.asarray(t_s, dtype=np.float64).reshape(-1))
        if self.n == 0:
            return np.full(t.shape, -1, dtype=np.intp)
        ends = checks.to_ns(self.intervals_s)
        k = np.searchsorted(ends[:, 0], t, side="right") - 1
        kc = np.clip(k, 0, self.n - 1)
        inside = (k >= 0) & (t <= ends[kc, 1])
        return np.where(inside, kc, -1).astype(np.intp)


def hold_window_s(noise_mm: float, dt_s: float) -> float:
    """The motion test's window (each side of a sample) for this noise and sample period, s."""
    nu = noise_mm * np.sqrt(max(dt_s, 0.0))
    w = _WINDOW_REF_S * (nu / _NU_REF) ** (2.0 / 7.0)
    return float(np.clip(w, *_WINDOW_RANGE_S))


def _runs(b: npt.NDArray[np.bool_]) -> tuple[npt.NDArray[np.intp], npt.NDArray[np.intp]]:
    """First and last index of each run of True."""
    edges = np.diff(np.concatenate([[0], b.astype(np.int8), [0]]))
    return np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1


@fill_doc
def detect_holds(
    t_s: npt.ArrayLike,
    wrist_mm: npt.ArrayLike,
    *,
    window_s: float | None = None,
    min_hold_s: float = MIN_HOLD_S,
    trusted: bool = False,
) -> Holds:
    """Find the locked holds of a session from its wrist positions (rule: module docstring).

    Parameters
    ----------
    t_s : (n,) array_like
        Sample times, s, increasing.
    %(wrist_mm)s
    window_s : float, optional
        Window of the motion test each side of a sample, s (> 0); default from the noise
        (:func:`hold_window_s`).
    min_hold_s : float
        Shortest hold, s (>= 0), compared in integer nanoseconds.
    %(trusted)s

    Returns
    -------
    Holds

    Raises
    ------
    InvalidInputError
        Wrong shapes, non-finite values, or bad parameters.
    """
    wrist = checks.points("wrist_mm", wrist_mm, trusted=trusted)
    n = wrist.shape[0]
    t = checks.times("t_s", t_s, n, trusted=trusted)
    if not ((window_s is None or window_s > 0) and min_hold_s >= 0):
        raise InvalidInputError(
            f"detect_holds: expected window_s > 0 (or None), min_hold_s >= 0, got "
            f"{window_s}, {min_hold_s}"
        )
    threshold = float(chi2.isf(HOLD_P_MOVE, 3))
    dt = float(np.median(np.diff(t))) if n > 1 else 0.0
    if n < 3 or not dt > 0:
        w = float(window_s or _WINDOW_RANGE_S[0])
        return Holds(
            np.zeros((0, 2)), np.zeros(n, bool), np.zeros(n), MIN_NOISE_MM, threshold, np.nan,
            np.nan, np.inf, 0.0, False, f"{n} samples are too few to find holds", w,
            float(min_hold_s),
        )  # fmt: skip
    d2 = wrist[2:] - 2.0 * wrist[1:-1] + wrist[:-2]
    noise = float(np.median(np.abs(d2))) * _MAD_TO_SD / np.sqrt(6.0)
    noise = min(max(noise, MIN_NOISE_MM), MAX_NOISE_MM)
    w = hold_window_s(noise, dt) if window_s is None else float(window_s)
    m = max(2, round(w / dt))
    # the mean of the m samples before each sample and of the m from it on, from running sums
    # of coordinates centred on the session's mean (no digits lost on long sessions)
    x = wrist - (np.ones(n) @ wrist) / n
    c = np.zeros((n + 1, 3))
    np.cumsum(x, axis=0, out=c[1:])
    i = np.arange(n)
    lo, hi = np.maximum(i - m, 0), np.minimum(i + m, n)
    n_l, n_r = np.maximum(i - lo, 1), np.maximum(hi - i, 1)
    d = (c[hi] - c[i]) / n_r[:, None] - (c[i] - c[lo]) / n_l[:, None]
    motion = np.einsum("ij,ij->i", d, d) / (noise**2 * (1.0 / n_l + 1.0 / n_r))
    motion[0] = motion[1]  # nothing before the first sample to compare it with
    still = motion < threshold
    a, b = _runs(~still)
    for s0, s1 in zip(a, b, strict=True):  # close moving stretches shorter than the window
        if s0 > 0 and s1 < n - 1 and s1 - s0 + 1 < m:
            still[s0 : s1 + 1] = True
    start, stop = _runs(still)
    t_ns = checks.to_ns(t)
    keep = (t_ns[stop] - t_ns[start]) >= checks.to_ns(min_hold_s)
    start, stop = start[keep], stop[keep]

    trim = round(TRIM_S / dt)
    tremor_free, tremor_thr, resolvable, reason = np.nan, np.nan, np.inf, None
    nyq = 0.5 / dt
    if TREMOR_BAND_HZ[1] >= 0.9 * nyq or n < 64:
        reason = (
            f"a pause cannot be told from a lock: {1 / dt:.3g} Hz is too slow to see the "
            f"{TREMOR_BAND_HZ[0]:g}-{TREMOR_BAND_HZ[1]:g} Hz tremor"
        )
    else:
        sos = butter(2, [TREMOR_BAND_HZ[0] / nyq, TREMOR_BAND_HZ[1] / nyq], "band", output="sos")
        h4 = np.abs(sosfreqz(sos, worN=4096)[1]) ** 4  # forward-backward: |H|^2, power |H|^4
        gain = float(h4.mean())  # the band's share of white noise's power
        dof_per_s = 6.0 * nyq * h4.sum() ** 2 / (h4**2).sum() / h4.size  # 3 coords x 2 B_eff
        power = np.einsum("ij,ij->i", *(sosfiltfilt(sos, x, axis=0),) * 2) / (3.0 * noise**2 * gain)
        near = np.zeros(n + 1, dtype=np.int64)
        np.add.at(near, np.maximum(start - trim, 0), 1)
        np.add.at(near, np.minimum(stop + trim + 1, n), -1)
        free = np.cumsum(near[:-1]) == 0
        n_free = int(np.count_nonzero(free))
        if n_free:
            tremor_free = float(power[free].mean())
        excess = tremor_free - 1.0
        sd_free = np.sqrt(2.0 / (dof_per_s * n_free * dt)) if n_free else np.inf
        if not excess > HOLD_Z * sd_free:
            reason = (
                "a pause cannot be told from a lock: no free-mode sample to measure the tremor"
                if not n_free
                else f"a pause cannot be told from a lock: the free wrist's "
                f"{TREMOR_BAND_HZ[0]:g}-{TREMOR_BAND_HZ[1]:g} Hz power is {tremor_free:.3g} x "
                f"its noise's, no tremor above the {noise:.2g} mm noise"
            )
        else:
            tremor_thr = 1.0 + 0.5 * excess
            resolvable = 2.0 * HOLD_Z**2 / (dof_per_s * (0.5 * excess) ** 2)
    unresolved = 0.0
    if reason is None:
        cum = np.zeros(n + 1)
        np.cumsum(power, out=cum[1:])
        ok = np.zeros(start.size, dtype=bool)
        for k, (s0, s1) in enumerate(zip(start, stop, strict=True)):
            a0, b0 = s0 + trim, s1 - trim + 1
            if (b0 - a0) * dt < resolvable:
                unresolved += float(t[s1] - t[s0])
                continue
            ok[k] = (cum[b0] - cum[a0]) / (b0 - a0) < tremor_thr
        start, stop = start[ok], stop[ok]
    mask = np.zeros(n, dtype=bool)
    if start.size:
        bounds = np.zeros(n + 1, dtype=np.int64)
        np.add.at(bounds, start, 1)
        np.add.at(bounds, stop + 1, -1)
        mask = np.cumsum(bounds[:-1]) > 0
    return Holds(
        intervals_s=np.column_stack([t[start], t[stop]]).astype(np.float64),
        mask=mask,
        motion=motion,
        noise_mm=noise,
        motion_threshold=threshold,
        tremor_free=float(tremor_free),
        tremor_threshold=float(tremor_thr),
        min_resolvable_s=float(resolvable),
        unresolved_s=unresolved,
        determined=reason is None,
        reason=reason,
        window_s=float(w),
        min_hold_s=float(min_hold_s),
    )
