"""Locked holds detected from the wrist's motion alone.

A free-wrist robot has two modes: *free* (the urologist moves the probe by hand) and *locked* (the
wrist is held still while a core is taken). The recording does not say which; the wrist does. In
locked mode the measured wrist moves only by its encoder noise; in free mode it moves with the
hand, and even when the hand pauses it carries the physiological tremor (6-12 Hz, a tenth of a
millimetre). So the rule is "the wrist moves no more than its measurement noise":

1. **Noise level.** The encoder noise ``sigma_n`` (per coordinate, mm) is estimated from the second
   differences of the wrist, which white noise dominates at a recording's rate (a tremor of
   amplitude ``a`` at frequency ``f`` contributes ``a (2 pi f / rate)^2`` to them, under a tenth of
   the noise at 150 Hz): ``sigma_n = median(|d2 W|) / 0.6745 / sqrt(6)`` over every coordinate,
   clipped to [:data:`MIN_NOISE_MM`, :data:`MAX_NOISE_MM`] (no encoder is noisier than half a
   millimetre: larger second differences are motion, a wrist that jumps from sample to sample).
2. **Local motion.** ``r_i``: the RMS (3-D) spread of the wrist samples of a centred window of
   ``window_s`` (default 0.5 s) about their mean, ``sqrt(mean |W|^2 - |mean W|^2)`` from running
   means (O(n), no per-sample loop). White noise alone gives ``r = sigma_n sqrt(3 (1 - 1/m))``
   for a window of m samples; a tremor or any motion of the hand raises it (a steady drift of
   speed v by ``v window_s / sqrt(12)``: below about 0.9 mm/s with the defaults, a drift counts
   as still).
3. **Still samples**: ``r_i < factor * sigma_n sqrt(3)`` (default ``factor`` 1.5).
4. **Holds**: runs of still samples lasting at least ``min_hold_s`` (default 2 s; a core takes
   longer than that, and a blip of quiet in free mode is not a hold).

With the simulator's defaults (encoder noise 0.05 mm, tremor 0.1 mm RMS per coordinate) a locked
hold gives ``r`` about 0.087 mm, a free-mode pause about 0.19 mm and the threshold is 0.13 mm. A
hand with no tremor at all would be indistinguishable from a locked wrist: the rule then finds its
pauses too (it cannot do better from the poses alone). Holds begin and end about half a window
late/early, as the window straddles the hold's edges.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.ndimage import uniform_filter1d

from fulcrum_analysis.core import _checks
from fulcrum_analysis.errors import InvalidInputError

__all__ = [
    "HOLD_FACTOR",
    "HOLD_WINDOW_S",
    "MAX_NOISE_MM",
    "MIN_HOLD_S",
    "MIN_NOISE_MM",
    "Holds",
    "detect_holds",
]

#: Length of the centred window over which the wrist's local motion is measured, s.
HOLD_WINDOW_S = 0.5
#: A sample is still when its local motion is below this multiple of pure noise's.
HOLD_FACTOR = 1.5
#: Shortest run of still samples that counts as a hold, s.
MIN_HOLD_S = 2.0
#: Floor of the estimated encoder noise, mm (quantised or filtered encoders can read 0).
MIN_NOISE_MM = 1e-3
#: Ceiling of the estimated encoder noise, mm.
MAX_NOISE_MM = 0.5

#: ``median(|x|) / 0.6745`` is the sd of a Gaussian ``x``; a second difference of white noise of
#: sd s has sd ``s sqrt(6)``.
_MAD_TO_SD = 1.0 / 0.6744897501960817


@dataclass(frozen=True, eq=False)
class Holds:
    """Locked holds of a session.

    Attributes
    ----------
    intervals_s : (k, 2) float64
        Start and end time of each hold, s (the first and last still sample), in time order.
    mask : (n,) bool
        True at samples inside a hold.
    motion_mm : (n,) float64
        Local RMS motion ``r_i`` of the wrist, mm (see the module docstring).
    noise_mm : float
        Estimated encoder noise per coordinate ``sigma_n``, mm.
    threshold_mm : float
        ``factor * sigma_n * sqrt(3)``: a sample is still below it, mm.
    window_s, factor, min_hold_s : float
        The rule's parameters.
    """

    intervals_s: npt.NDArray[np.float64]
    mask: npt.NDArray[np.bool_]
    motion_mm: npt.NDArray[np.float64]
    noise_mm: float
    threshold_mm: float
    window_s: float
    factor: float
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
        """Index of the hold containing each time, -1 where none does.

        Parameters
        ----------
        t_s : (m,) array_like
            Times, s.

        Returns
        -------
        (m,) intp
        """
        t = np.asarray(t_s, dtype=np.float64).reshape(-1)
        if self.n == 0:
            return np.full(t.shape, -1, dtype=np.intp)
        k = np.searchsorted(self.intervals_s[:, 0], t, side="right") - 1
        kc = np.clip(k, 0, self.n - 1)
        inside = (k >= 0) & (t <= self.intervals_s[kc, 1])
        return np.where(inside, kc, -1).astype(np.intp)


def detect_holds(
    t_s: npt.ArrayLike,
    wrist_mm: npt.ArrayLike,
    *,
    window_s: float = HOLD_WINDOW_S,
    factor: float = HOLD_FACTOR,
    min_hold_s: float = MIN_HOLD_S,
) -> Holds:
    """Find the locked holds of a session from its wrist positions (rule: module docstring).

    Parameters
    ----------
    t_s : (n,) array_like
        Sample times, s, increasing.
    wrist_mm : (n, 3) array_like
        Measured wrist centres W, mm.
    window_s : float
        Window of the local motion, s (> 0).
    factor : float
        Threshold in units of pure noise's local motion (> 1).
    min_hold_s : float
        Shortest hold, s (>= 0).

    Returns
    -------
    Holds

    Raises
    ------
    InvalidInputError
        Wrong shapes, non-finite values, or bad parameters.
    """
    wrist = _checks.points("wrist_mm", wrist_mm)
    t = np.asarray(t_s, dtype=np.float64)
    n = wrist.shape[0]
    if t.shape != (n,):
        raise InvalidInputError(f"t_s has shape {t.shape}, expected ({n},)")
    _checks.finite("t_s", t)
    if not (window_s > 0 and factor > 1 and min_hold_s >= 0):
        raise InvalidInputError(
            f"detect_holds: expected window_s > 0, factor > 1, min_hold_s >= 0, got "
            f"{window_s}, {factor}, {min_hold_s}"
        )
    if n < 3:
        empty = float(factor * MIN_NOISE_MM * np.sqrt(3.0))
        return Holds(
            np.zeros((0, 2)), np.zeros(n, bool), np.zeros(n), MIN_NOISE_MM, empty,
            float(window_s), float(factor), float(min_hold_s),
        )  # fmt: skip
    d2 = wrist[2:] - 2.0 * wrist[1:-1] + wrist[:-2]
    noise = float(np.median(np.abs(d2))) * _MAD_TO_SD / np.sqrt(6.0)
    noise = min(max(noise, MIN_NOISE_MM), MAX_NOISE_MM)
    dt = float(np.median(np.diff(t)))
    m = int(max(3, round(window_s / dt))) if dt > 0 else 3
    # spread of the window's samples about the window's mean: mean |x|^2 - |mean x|^2, of
    # coordinates centred on the session's mean (scipy's running sums then lose no digits)
    x = wrist - (np.ones(n) @ wrist) / n
    mean = uniform_filter1d(x, m, axis=0, mode="nearest")
    mean_sq = uniform_filter1d(np.einsum("ij,ij->i", x, x), m, mode="nearest")
    motion = np.sqrt(np.clip(mean_sq - np.einsum("ij,ij->i", mean, mean), 0.0, None))
    threshold = factor * noise * np.sqrt(3.0)
    still = motion < threshold
    edges = np.diff(np.concatenate([[0], still.astype(np.int8), [0]]))
    start = np.flatnonzero(edges == 1)
    stop = np.flatnonzero(edges == -1) - 1  # last still sample of each run
    keep = (t[stop] - t[start]) >= min_hold_s
    start, stop = start[keep], stop[keep]
    mask = np.zeros(n, dtype=bool)
    if start.size:
        bounds = np.zeros(n + 1, dtype=np.int64)
        np.add.at(bounds, start, 1)
        np.add.at(bounds, stop + 1, -1)
        mask = np.cumsum(bounds[:-1]) > 0
    return Holds(
        intervals_s=np.column_stack([t[start], t[stop]]).astype(np.float64),
        mask=mask,
        motion_mm=motion,
        noise_mm=noise,
        threshold_mm=float(threshold),
        window_s=float(window_s),
        factor=float(factor),
        min_hold_s=float(min_hold_s),
    )
