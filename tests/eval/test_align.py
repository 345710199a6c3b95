"""The Umeyama similarity alignment, against a known transform."""
import numpy as np
import pytest

from org_pyg.eval.align import align_poses, umeyama


def test_recovers_a_known_similarity():
    rng = np.random.default_rng(0)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    R = q * np.sign(np.linalg.det(q))  # a rotation, det +1
    s, t = 2.5, np.array([1.0, -2.0, 0.5])
    src = rng.normal(size=(20, 3))
    dst = s * src @ R.T + t
    s_hat, R_hat, t_hat = umeyama(src, dst)
    assert s_hat == pytest.approx(s, abs=1e-12)
    np.testing.assert_allclose(R_hat, R, atol=1e-12)
    np.testing.assert_allclose(t_hat, t, atol=1e-12)
    # noise: a least-squares fit, close to the truth
    s_n, R_n, _ = umeyama(src, dst + rng.normal(scale=1e-3, size=dst.shape))
    assert abs(s_n - s) < 1e-2 and np.abs(R_n - R).max() < 1e-2


def test_a_mirrored_set_still_gets_a_rotation():
    rng = np.random.default_rng(1)
    src = rng.normal(size=(10, 3))
    dst = src * np.array([1.0, 1.0, -1.0])  # a reflection: no rotation fits exactly
    _, R, _ = umeyama(src, dst)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)
    s, R, t = umeyama(src, src + 3.0, with_scale=False)
    assert s == 1.0 and np.allclose(R, np.eye(3), atol=1e-12) and np.allclose(t, 3.0)


def test_bad_input():
    with pytest.raises(ValueError, match="same shape|one shape"):
        umeyama(np.zeros((4, 3)), np.zeros((5, 3)))
    with pytest.raises(ValueError, match="same point"):
        umeyama(np.ones((4, 3)), np.zeros((4, 3)))


def random_poses(rng, n):
    out = np.tile(np.eye(4), (n, 1, 1))
    for i in range(n):
        q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        out[i, :3, :3] = q * np.sign(np.linalg.det(q))
        out[i, :3, 3] = rng.normal(size=3)
    return out


def test_align_poses_undoes_a_known_similarity():
    rng = np.random.default_rng(2)
    truth = random_poses(rng, 12)
    # the same cameras in another frame: X_src = (R0ᵀ (X - t0)) / s0
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    R0 = q * np.sign(np.linalg.det(q))
    s0, t0 = 0.3, np.array([2.0, -1.0, 4.0])
    src = truth.copy()
    src[:, :3, :3] = R0.T @ truth[:, :3, :3]
    src[:, :3, 3] = (truth[:, :3, 3] - t0) @ R0 / s0
    s, R, t = umeyama(src[:, :3, 3], truth[:, :3, 3])
    out = align_poses(src, s, R, t)
    np.testing.assert_allclose(out, truth, atol=1e-10)
    assert out.shape == (12, 4, 4) and out.dtype == np.float64
    # [N, 3, 4] input, and the identity leaves poses alone
    np.testing.assert_allclose(align_poses(truth[:, :3], 1.0, np.eye(3), np.zeros(3)), truth,
                               atol=0)
    # the scale moves centres only
    scaled = align_poses(truth, 2.0, np.eye(3), np.zeros(3))
    np.testing.assert_array_equal(scaled[:, :3, :3], truth[:, :3, :3])
    np.testing.assert_allclose(scaled[:, :3, 3], 2 * truth[:, :3, 3])
    with pytest.raises(ValueError, match="align_poses"):
        align_poses(truth[0], s, R, t)
