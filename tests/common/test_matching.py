"""Rigid motions from matched 3D points: Kabsch and the RANSAC consensus the point nodes use."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from common.matching import kabsch, rigid_consensus

pytestmark = pytest.mark.unit


def _motion(seed: int):
    rng = np.random.default_rng(seed)
    R = Rotation.random(random_state=seed).as_matrix()
    return rng, R, rng.uniform(-0.2, 0.2, 3)


def test_kabsch_recovers_a_motion_batched_and_never_a_reflection():
    rng, R, t = _motion(0)
    A = rng.normal(size=(5, 30, 3)) * 0.03
    R_hat, t_hat = kabsch(A, A @ R.T + t)
    assert R_hat.shape == (5, 3, 3) and t_hat.shape == (5, 3)
    np.testing.assert_allclose(R_hat, np.broadcast_to(R, (5, 3, 3)), atol=1e-9)
    np.testing.assert_allclose(t_hat, np.broadcast_to(t, (5, 3)), atol=1e-9)
    mirrored = A[0] * [1.0, 1.0, -1.0]  # the best orthogonal map is a mirror: the rotation stays proper
    assert np.linalg.det(kabsch(A[0], mirrored)[0]) == pytest.approx(1.0)
    w = np.ones(30)
    w[:10] = 0.0  # zero weight: those pairs do not count
    B = A[0] @ R.T + t
    B[:10] += 1.0
    np.testing.assert_allclose(kabsch(A[0], B, w)[0], R, atol=1e-9)


def test_the_consensus_outvotes_wrong_matches():
    rng, R, t = _motion(1)
    A = rng.normal(size=(50, 3)) * 0.03
    B = A @ R.T + t + rng.normal(size=(50, 3)) * 0.001
    wrong = rng.random(50) < 0.5
    B[wrong] = t + rng.normal(size=(wrong.sum(), 3)) * 0.03  # elsewhere on the object
    R_hat, t_hat, inliers = rigid_consensus(A, B, rng, threshold=0.006)
    np.testing.assert_array_equal(inliers, ~wrong)
    assert np.degrees(Rotation.from_matrix(R_hat @ R.T).magnitude()) < 1.0
    assert np.linalg.norm(t_hat - t) < 0.002


def test_too_few_agreeing_pairs_give_no_motion_and_bad_shapes_are_named():
    rng = np.random.default_rng(2)
    A = rng.normal(size=(20, 3))
    assert rigid_consensus(A, rng.normal(size=(20, 3)), rng, threshold=1e-4) is None  # nothing agrees
    assert rigid_consensus(A[:2], A[:2], rng) is None  # fewer than 3 pairs
    with pytest.raises(ValueError, match="20 points for 19"):
        rigid_consensus(A, A[:19], rng)
