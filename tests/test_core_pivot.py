"""Pivot calibration on recorded tracker data (scikit-surgery, LSQRRecipes) and planted poses."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fulcrum_analysis.core.fulcrum import fit_fulcrum
from fulcrum_analysis.core.pivot import (
    pivot_calibration,
    pivot_calibration_from_matrices,
    pivot_lines,
    rotations_from_quaternions,
)
from fulcrum_analysis.errors import IllConditionedError, InvalidInputError

# what the source projects' own tests assert
SKS_OFFSET = np.array([-14.476, 395.143, -7.558])
SKS_PIVOT = np.array([-805.285, -85.448, -2112.066])
SKS_RMS = 1.838
LSQR_OFFSET = np.array([-17.7799, 1.1113, -156.865])
LSQR_PIVOT = np.array([146.901, -62.9689, -1042.14])


@pytest.fixture(scope="module")
def sksurgery_matrices(fixtures_dir: Path) -> np.ndarray:
    data = np.loadtxt(
        fixtures_dir / "pivot" / "sksurgery-pivot-poses.csv", delimiter=",", skiprows=1
    )
    assert data.shape == (1151, 17)
    return data[:, 1:].reshape(-1, 4, 4)


@pytest.fixture(scope="module")
def lsqr_poses(fixtures_dir: Path) -> np.ndarray:
    data = np.loadtxt(fixtures_dir / "pivot" / "lsqrrecipes-pivot-clean.txt")
    assert data.shape == (481, 7)
    return data


def test_scikit_surgery_fixture_reproduces_its_published_calibration(sksurgery_matrices) -> None:
    cal = pivot_calibration_from_matrices(sksurgery_matrices)
    np.testing.assert_allclose(cal.tip_offset_mm, SKS_OFFSET, atol=0.01)
    np.testing.assert_allclose(cal.pivot_mm, SKS_PIVOT, atol=0.01)
    assert cal.rms_mm == pytest.approx(SKS_RMS, abs=5e-4)
    assert cal.n == 1151


def test_lsqrrecipes_fixture_reproduces_its_published_calibration(lsqr_poses) -> None:
    rot = rotations_from_quaternions(lsqr_poses[:, 3:])
    cal = pivot_calibration(rot, lsqr_poses[:, :3])
    np.testing.assert_allclose(cal.tip_offset_mm, LSQR_OFFSET, atol=1.0)
    np.testing.assert_allclose(cal.pivot_mm, LSQR_PIVOT, atol=1.0)


def test_fulcrum_of_the_recorded_tool_lines_is_the_published_pivot(
    sksurgery_matrices, lsqr_poses
) -> None:
    rot, trans = sksurgery_matrices[:, :3, :3], sksurgery_matrices[:, :3, 3]
    lines = pivot_lines(rot, trans, SKS_OFFSET)
    fit = fit_fulcrum(lines.origin_mm, lines.direction)
    assert np.linalg.norm(fit.fulcrum_mm - SKS_PIVOT) < 0.5
    assert not fit.behind_wrist  # the pivot lies toward the tip of every pose

    rot = rotations_from_quaternions(lsqr_poses[:, 3:])
    lines = pivot_lines(rot, lsqr_poses[:, :3], LSQR_OFFSET)
    fit = fit_fulcrum(lines.origin_mm, lines.direction)
    assert np.linalg.norm(fit.fulcrum_mm - LSQR_PIVOT) < 0.5


def test_planted_pivot_is_recovered_exactly_and_rms_matches_the_noise() -> None:
    rng = np.random.default_rng(0)
    offset = np.array([3.0, -20.0, 180.0])
    pivot = np.array([100.0, 50.0, -900.0])
    tilt = Rotation.from_rotvec(rng.normal(scale=0.3, size=(400, 3)))
    rot = tilt.as_matrix()
    trans = pivot - np.einsum("nij,j->ni", rot, offset)
    cal = pivot_calibration(rot, trans)
    np.testing.assert_allclose(cal.tip_offset_mm, offset, atol=1e-9)
    np.testing.assert_allclose(cal.pivot_mm, pivot, atol=1e-9)
    assert cal.rms_mm < 1e-9
    noisy = pivot_calibration(rot, trans + rng.normal(scale=0.5, size=trans.shape))
    # rms of 3n residual entries with 6 parameters fitted: 0.5 sqrt(1 - 6 / 3n)
    assert noisy.rms_mm == pytest.approx(0.5 * np.sqrt(1 - 6 / 1200), rel=0.08)
    assert np.linalg.norm(noisy.pivot_mm - pivot) < 0.3


def test_a_tool_that_does_not_rotate_is_refused() -> None:
    rot = np.repeat(np.eye(3)[None], 10, axis=0)
    trans = np.random.default_rng(1).normal(size=(10, 3))
    with pytest.raises(IllConditionedError, match=r"^pivot calibration is ill-conditioned: sing"):
        pivot_calibration(rot, trans)
    with pytest.raises(IllConditionedError, match=r"needs at least 2 poses, got 1$"):
        pivot_calibration(rot[:1], trans[:1])


def test_quaternions_match_scipy_and_bad_input() -> None:
    q = np.random.default_rng(2).normal(size=(50, 4))
    np.testing.assert_allclose(
        rotations_from_quaternions(q), Rotation.from_quat(q).as_matrix(), atol=1e-12
    )
    with pytest.raises(InvalidInputError, match=r"zero-norm quaternion at row 1$"):
        rotations_from_quaternions([[0, 0, 0, 1.0], [0, 0, 0, 0]])
    with pytest.raises(InvalidInputError, match=r"^matrices has shape \(2, 3, 4\), expected"):
        pivot_calibration_from_matrices(np.zeros((2, 3, 4)))
    with pytest.raises(InvalidInputError, match=r"^tip_offset_mm is zero"):
        pivot_lines(np.eye(3)[None], np.zeros((1, 3)), np.zeros(3))
    with pytest.raises(InvalidInputError, match=r"^rotations is not finite"):
        pivot_calibration(np.full((3, 3, 3), np.nan), np.zeros((3, 3)))
