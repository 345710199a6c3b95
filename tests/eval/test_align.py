"""The Umeyama similarity alignment, against a known transform."""
import numpy as np
import pytest

from org_pyg.eval.align import umeyama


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
