import math

import numpy as np
import pytest
import torch

from org_pyg import geometry as G

DT = torch.float64
AXES = {"x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0), "z": (0.0, 0.0, 1.0)}


def axis_rotation(axis, theta):
    """Elementary rotation matrix written out by hand."""
    c, s = math.cos(theta), math.sin(theta)
    if axis == "x":
        m = [[1, 0, 0], [0, c, -s], [0, s, c]]
    elif axis == "y":
        m = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
    else:
        m = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    return torch.tensor(m, dtype=DT)


def rodrigues(axis, theta):
    a = torch.tensor(axis, dtype=DT)
    a = a / a.norm()
    K = torch.tensor([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]], dtype=DT)
    return torch.eye(3, dtype=DT) + math.sin(theta) * K + (1 - math.cos(theta)) * K @ K


def random_quaternions(n, seed=0):
    g = torch.Generator().manual_seed(seed)
    q = torch.randn(n, 4, generator=g, dtype=DT)
    return G.normalize_quaternion(q)


@pytest.mark.parametrize("axis", ["x", "y", "z"])
@pytest.mark.parametrize("deg", [0.0, 30.0, 90.0, 135.0, 179.0, 180.0])
def test_axis_rotations_known_quaternions(axis, deg):
    theta = math.radians(deg)
    R = axis_rotation(axis, theta)
    expected = torch.tensor([math.cos(theta / 2)] + [math.sin(theta / 2) * a for a in AXES[axis]],
                            dtype=DT)
    q = G.rotation_matrix_to_quaternion(R)
    torch.testing.assert_close(q, expected, atol=1e-12, rtol=0)
    torch.testing.assert_close(G.quaternion_to_rotation_matrix(expected), R, atol=1e-12, rtol=0)
    # log quaternion: half the angle about the axis
    expected_log = torch.tensor([theta / 2 * a for a in AXES[axis]], dtype=DT)
    torch.testing.assert_close(G.qlog(q), expected_log, atol=1e-12, rtol=0)


def test_half_turns_about_oblique_axes():
    for axis in [(1.0, 1.0, 0.0), (0.0, 1.0, -1.0), (1.0, -2.0, 3.0), (-1.0, 0.0, 1e-3)]:
        a = torch.tensor(axis, dtype=DT)
        a = a / a.norm()
        R = 2 * torch.outer(a, a) - torch.eye(3, dtype=DT)  # 180° about a
        q = G.rotation_matrix_to_quaternion(R)
        assert abs(float(q[0])) < 1e-12
        # sign of a half-turn quaternion is arbitrary when w = 0
        assert abs(abs(float(q[1:] @ a)) - 1.0) < 1e-12
        torch.testing.assert_close(G.quaternion_to_rotation_matrix(q), R, atol=1e-12, rtol=0)
        assert abs(float(G.qlog(q).norm()) - math.pi / 2) < 1e-12


def test_identity():
    I = torch.eye(3, dtype=DT)
    torch.testing.assert_close(G.rotation_matrix_to_quaternion(I),
                               torch.tensor([1.0, 0, 0, 0], dtype=DT))
    torch.testing.assert_close(G.qlog(torch.tensor([1.0, 0, 0, 0], dtype=DT)),
                               torch.zeros(3, dtype=DT))
    torch.testing.assert_close(G.qexp(torch.zeros(3, dtype=DT)),
                               torch.tensor([1.0, 0, 0, 0], dtype=DT))
    torch.testing.assert_close(G.tq_to_matrix(torch.zeros(3), torch.tensor([1.0, 0, 0, 0])),
                               torch.eye(4))


def test_matches_rodrigues_random_axes():
    g = torch.Generator().manual_seed(1)
    for _ in range(20):
        axis = torch.randn(3, generator=g, dtype=DT).tolist()
        theta = float(torch.rand(1, generator=g, dtype=DT)) * math.pi
        a = torch.tensor(axis, dtype=DT) / torch.tensor(axis, dtype=DT).norm()
        q = G.qexp(a * theta / 2)
        torch.testing.assert_close(G.quaternion_to_rotation_matrix(q), rodrigues(axis, theta),
                                   atol=1e-12, rtol=0)


def test_random_round_trips_batched():
    q = random_quaternions(200).view(10, 20, 4)
    R = G.quaternion_to_rotation_matrix(q)
    assert R.shape == (10, 20, 3, 3)
    torch.testing.assert_close(R @ R.transpose(-1, -2), torch.eye(3, dtype=DT).expand_as(R))
    torch.testing.assert_close(torch.linalg.det(R), torch.ones(10, 20, dtype=DT))
    q2 = G.rotation_matrix_to_quaternion(R)
    assert (q2[..., 0] >= 0).all()
    torch.testing.assert_close(q2, q, atol=1e-12, rtol=0)
    torch.testing.assert_close(G.qexp(G.qlog(q)), q, atol=1e-12, rtol=0)
    u = G.qlog(q)
    assert (u.norm(dim=-1) <= math.pi / 2 + 1e-12).all()
    torch.testing.assert_close(G.qlog(G.qexp(u)), u, atol=1e-12, rtol=0)


def test_log_stable_near_zero_and_pi():
    for theta in [1e-12, 1e-8, 1e-5, math.pi - 1e-5, math.pi - 1e-9, math.pi]:
        for dtype, tol in [(torch.float64, 1e-12), (torch.float32, 1e-6)]:
            q = torch.tensor([math.cos(theta / 2), 0.0, math.sin(theta / 2), 0.0], dtype=dtype)
            u = G.qlog(q)
            assert torch.isfinite(u).all()
            assert abs(float(u[1]) - theta / 2) < tol * max(theta, 1.0)
            assert abs(float(u[0])) == 0 and abs(float(u[2])) == 0


def test_gradients_finite_at_identity():
    q = torch.tensor([[1.0, 0.0, 0.0, 0.0]], dtype=DT, requires_grad=True)
    G.qlog(q).sum().backward()
    assert torch.isfinite(q.grad).all()
    # d qlog / d v = I at the identity
    torch.testing.assert_close(q.grad, torch.tensor([[0.0, 1.0, 1.0, 1.0]], dtype=DT))

    u = torch.zeros(2, 3, dtype=DT, requires_grad=True)
    G.qexp(u).sum().backward()
    torch.testing.assert_close(u.grad, torch.ones(2, 3, dtype=DT))

    R = torch.eye(3, dtype=DT, requires_grad=True)
    G.rotation_matrix_to_quaternion(R).sum().backward()
    assert torch.isfinite(R.grad).all()

    p = torch.zeros(4, 6, dtype=DT, requires_grad=True)
    G.relative_pose6(p, p.detach().clone()).abs().sum().backward()
    assert torch.isfinite(p.grad).all()


def test_gradcheck_random_points():
    g = torch.Generator().manual_seed(3)
    q = random_quaternions(5, seed=4).requires_grad_()
    u = (0.5 * torch.randn(5, 3, generator=g, dtype=DT)).requires_grad_()
    R = G.quaternion_to_rotation_matrix(random_quaternions(5, seed=5)).requires_grad_()
    p = torch.randn(5, 6, generator=g, dtype=DT).mul(0.5).requires_grad_()
    assert torch.autograd.gradcheck(G.qlog, (q,))
    assert torch.autograd.gradcheck(G.qexp, (u,))
    assert torch.autograd.gradcheck(G.rotation_matrix_to_quaternion, (R,))
    other = p.detach().flip(0).clone()  # row 2 coincides: relative pose at the identity
    assert torch.autograd.gradcheck(lambda a: G.relative_pose6(a, other), (p,))
    assert torch.autograd.gradcheck(G.qlog, (torch.tensor([[1.0, 0, 0, 0]], dtype=DT,
                                                          requires_grad=True),))


def test_multiply_conjugate_apply():
    a, b = random_quaternions(50, 6), random_quaternions(50, 7)
    Ra, Rb = G.quaternion_to_rotation_matrix(a), G.quaternion_to_rotation_matrix(b)
    torch.testing.assert_close(G.quaternion_to_rotation_matrix(G.quaternion_multiply(a, b)),
                               Ra @ Rb)
    ident = G.quaternion_multiply(a, G.quaternion_conjugate(a))
    torch.testing.assert_close(ident, torch.tensor([1.0, 0, 0, 0], dtype=DT).expand_as(a))
    v = torch.randn(50, 3, dtype=DT)
    torch.testing.assert_close(G.quaternion_apply(a, v), (Ra @ v[..., None])[..., 0])
    # 90° about z sends x to y
    qz = torch.tensor([math.cos(math.pi / 4), 0, 0, math.sin(math.pi / 4)], dtype=DT)
    torch.testing.assert_close(G.quaternion_apply(qz, torch.tensor([1.0, 0, 0], dtype=DT)),
                               torch.tensor([0.0, 1.0, 0], dtype=DT))


def test_normalize_forces_positive_w():
    q = torch.tensor([[-2.0, 0.0, 0.0, 0.0], [0.0, 0.0, 3.0, 4.0], [-1.0, 1.0, -1.0, 1.0]])
    expected = torch.tensor([[1.0, 0, 0, 0], [0, 0, 0.6, 0.8], [0.5, -0.5, 0.5, -0.5]])
    torch.testing.assert_close(G.normalize_quaternion(q), expected)


def test_slerp():
    ident = torch.tensor([1.0, 0, 0, 0], dtype=DT)
    theta = math.radians(100)
    qz = torch.tensor([math.cos(theta / 2), 0, 0, math.sin(theta / 2)], dtype=DT)
    t = torch.tensor([0.0, 0.25, 0.5, 1.0], dtype=DT)
    out = G.quaternion_slerp(ident.expand(4, 4), qz.expand(4, 4), t)
    expected = torch.stack([torch.tensor([math.cos(s * theta / 2), 0, 0, math.sin(s * theta / 2)],
                                         dtype=DT) for s in t.tolist()])
    torch.testing.assert_close(out, expected)
    # shortest path: -qz is the same rotation
    torch.testing.assert_close(G.quaternion_slerp(ident, -qz, 0.5), expected[2])
    # nearly equal quaternions
    torch.testing.assert_close(G.quaternion_slerp(qz, qz, 0.3), qz)


def test_pose_conversions_and_relative_pose():
    q = random_quaternions(8, 8)
    t = torch.randn(8, 3, dtype=DT)
    T = G.tq_to_matrix(t, q)
    assert T.shape == (8, 4, 4)
    torch.testing.assert_close(T[:, 3], torch.tensor([0, 0, 0, 1.0], dtype=DT).expand(8, 4))
    t2, q2 = G.matrix_to_tq(T)
    torch.testing.assert_close(t2, t)
    torch.testing.assert_close(q2, q)
    p = G.matrix_to_pose6(T)
    torch.testing.assert_close(p, torch.cat([t, G.qlog(q)], -1))
    torch.testing.assert_close(G.pose6_to_matrix(p), T)
    torch.testing.assert_close(G.invert_pose(T), torch.linalg.inv(T))

    Ta, Tb = T[:4], T[4:]
    rel = G.relative_pose(Ta, Tb)
    torch.testing.assert_close(Ta @ rel, Tb)
    trel, qrel = G.relative_tq(t[:4], q[:4], t[4:], q[4:])
    t_ref, q_ref = G.matrix_to_tq(rel)
    torch.testing.assert_close(trel, t_ref)
    torch.testing.assert_close(qrel, q_ref)
    torch.testing.assert_close(G.relative_pose6(p[:4], p[4:]), G.matrix_to_pose6(rel))


def test_relative_pose_known_value():
    Rz = axis_rotation("z", math.pi / 2)
    Ta = torch.eye(4, dtype=DT)
    Ta[:3, :3], Ta[:3, 3] = Rz, torch.tensor([1.0, 0, 0], dtype=DT)
    Tb = Ta.clone()
    Tb[:3, 3] = torch.tensor([1.0, 1.0, 0], dtype=DT)
    rel = G.relative_pose(Ta, Tb)
    expected = torch.eye(4, dtype=DT)
    expected[:3, 3] = torch.tensor([1.0, 0, 0], dtype=DT)  # camera b is 1 m along a's x
    torch.testing.assert_close(rel, expected)


def test_errors():
    t_hat = torch.tensor([[3.0, 4.0, 0.0], [1.0, 1.0, 1.0]])
    t = torch.tensor([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]])
    torch.testing.assert_close(G.translation_error(t_hat, t), torch.tensor([5.0, 0.0]))
    ident = torch.tensor([1.0, 0, 0, 0], dtype=DT)
    qs = torch.stack([G.qexp(torch.tensor([0, 0, math.radians(d) / 2], dtype=DT))
                      for d in [0.0, 10.0, 90.0, 180.0]])
    torch.testing.assert_close(G.quaternion_angular_error(qs, ident),
                               torch.tensor([0.0, 10.0, 90.0, 180.0], dtype=DT))
    # sign and scale invariant, exactly zero for equal inputs
    torch.testing.assert_close(G.quaternion_angular_error(-2 * qs, qs), torch.zeros(4, dtype=DT),
                               atol=1e-5, rtol=0)
    q32 = random_quaternions(100, 9).float()
    err = G.quaternion_angular_error(q32, q32)
    assert torch.isfinite(err).all() and (err < 0.05).all()


def test_numpy_in_numpy_out():
    T = np.eye(4)
    T[:3, 3] = [1.0, 2.0, 3.0]
    p = G.matrix_to_pose6(T)
    assert isinstance(p, np.ndarray) and p.dtype == np.float64
    np.testing.assert_allclose(p, [1, 2, 3, 0, 0, 0])
    t, q = G.matrix_to_tq(T[None])
    assert isinstance(t, np.ndarray) and isinstance(q, np.ndarray)
    np.testing.assert_allclose(q, [[1, 0, 0, 0]])
    np.testing.assert_allclose(G.pose6_to_matrix(p), T)
    out = G.quaternion_slerp(np.array([1.0, 0, 0, 0]), np.array([0.0, 0, 0, 1]), 0.5)
    np.testing.assert_allclose(out, [math.sqrt(0.5), 0, 0, math.sqrt(0.5)])


def test_shape_errors_name_the_argument():
    with pytest.raises(ValueError, match="q must have shape"):
        G.qlog(torch.zeros(3))
    with pytest.raises(ValueError, match="R must have shape"):
        G.rotation_matrix_to_quaternion(torch.zeros(4, 4))
    with pytest.raises(ValueError, match="T must have shape"):
        G.matrix_to_tq(torch.zeros(4))


def test_runs_on_device(device):
    q = random_quaternions(4).to(device)
    R = G.quaternion_to_rotation_matrix(q)
    assert R.device.type == device.type
    torch.testing.assert_close(G.rotation_matrix_to_quaternion(R), q)
