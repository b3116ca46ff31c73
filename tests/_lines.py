"""Synthetic bundles of probe axes through a known fulcrum, shared by the core tests."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def cone_axes(
    rng: np.random.Generator, n: int, half_angle_deg: float, mean_dir: np.ndarray | None = None
) -> np.ndarray:
    """(n, 3) unit axes spread uniformly (in solid angle) in a cone about ``mean_dir``."""
    if mean_dir is None:
        mean_dir = rng.normal(size=3)
    m = np.asarray(mean_dir, dtype=float)
    m = m / np.linalg.norm(m)
    cos_max = np.cos(np.radians(half_angle_deg))
    cos_t = rng.uniform(cos_max, 1.0, size=n)
    sin_t = np.sqrt(1.0 - cos_t**2)
    phi = rng.uniform(0.0, 2 * np.pi, size=n)
    # orthonormal basis (a, b, m)
    a = np.cross(m, [1.0, 0.0, 0.0] if abs(m[0]) < 0.9 else [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(m, a)
    return (
        cos_t[:, None] * m + (sin_t * np.cos(phi))[:, None] * a + (sin_t * np.sin(phi))[:, None] * b
    )


def lines_through(
    rng: np.random.Generator,
    fulcrum_mm: np.ndarray,
    n: int,
    half_angle_deg: float,
    sigma_mm: float = 0.0,
    depth_mm: tuple[float, float] = (150.0, 350.0),
):
    """Wrists behind ``fulcrum_mm`` on axes in a cone, moved by isotropic N(0, sigma^2) noise.

    Returns (wrist_mm (n, 3), axis (n, 3)). The noise component along each axis does not change
    the line, so each line's perpendicular offset is N(0, sigma^2 I_2): the model of the fit.
    """
    u = cone_axes(rng, n, half_angle_deg)
    s = rng.uniform(*depth_mm, size=n)
    wrist = np.asarray(fulcrum_mm) - u * s[:, None] + sigma_mm * rng.normal(size=(n, 3))
    return wrist, u


def random_frame(rng: np.random.Generator):
    """A random rotation matrix (3, 3) and a translation (3,) of up to ~1 m."""
    return Rotation.random(random_state=rng).as_matrix(), rng.uniform(-1000, 1000, size=3)


def ar1_pivoting(
    rng: np.random.Generator,
    n: int,
    rho: float,
    sigma_mm: float,
    rate_hz: float = 150.0,
):
    """A probe pivoting smoothly about the origin, its wrist moved by AR(1)-correlated noise.

    The axis tilts by 3-9 degrees from +y and turns once every 10 s; the wrist is 180-260 mm
    behind the origin. The wrist noise is a 3D AR(1) process with lag-1 correlation ``rho`` and
    stationary sd ``sigma_mm`` per component (started in its stationary law), so the lines'
    offsets are serially correlated with an integrated autocorrelation ``(1 + rho) / (1 - rho)``
    while the geometry changes slowly over the correlation time.

    Returns t_s (n,), wrist_mm (n, 3), axis (n, 3); the true fulcrum is the origin.
    """
    t = np.arange(n) / rate_hz
    phase = 2 * np.pi * t / 10.0 + rng.uniform(0, 2 * np.pi)
    tilt = np.radians(6.0 + 3.0 * np.sin(2 * np.pi * t / 7.0))
    axis = np.stack(
        [np.sin(tilt) * np.cos(phase), np.cos(tilt), np.sin(tilt) * np.sin(phase)], axis=1
    )
    depth = 220.0 + 40.0 * np.sin(2 * np.pi * t / 13.0)
    from scipy.signal import lfilter

    z = rng.normal(size=(n, 3))
    z[1:] *= np.sqrt(1.0 - rho**2)
    noise = lfilter([1.0], [1.0, -rho], z, axis=0)  # e_i = rho e_(i-1) + z_i
    return t, -axis * depth[:, None] + sigma_mm * noise, axis
