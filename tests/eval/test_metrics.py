import json
import math

import numpy as np
import pytest
import torch

from org_pyg.eval.metrics import (THRESHOLDS, ErrorSummary, pose_errors, summarize,
                                  threshold_key)
from org_pyg.eval.prediction import to_json


def _rot_z(deg):
    a = math.radians(deg)
    T = np.eye(4)
    T[:2, :2] = [[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]]
    return T


def test_pure_translation():
    gt = np.tile(np.eye(4), (3, 1, 1))
    pred = gt.copy()
    pred[0, :3, 3] = [3.0, 4.0, 0.0]
    pred[1, :3, 3] = [0.0, 0.0, -0.2]
    e = pose_errors(pred, gt)
    np.testing.assert_allclose(e["translation"], [5.0, 0.2, 0.0], atol=1e-12)
    np.testing.assert_allclose(e["rotation"], 0.0, atol=1e-6)
    assert isinstance(e["translation"], np.ndarray) and e["translation"].shape == (3,)


def test_rotations_90_and_180():
    gt = np.tile(np.eye(4), (3, 1, 1))
    pred = np.stack([_rot_z(90), _rot_z(180), _rot_z(-30)])
    pred[:, :3, 3] = gt[:, :3, 3]  # no translation
    e = pose_errors(pred, gt)
    np.testing.assert_allclose(e["rotation"], [90.0, 180.0, 30.0], atol=1e-5)
    np.testing.assert_allclose(e["translation"], 0.0, atol=1e-12)


def test_rotation_relative_to_non_identity_gt():
    gt = np.stack([_rot_z(45)])
    pred = np.stack([_rot_z(45 + 90)])
    np.testing.assert_allclose(pose_errors(pred, gt)["rotation"], [90.0], atol=1e-5)


def test_tq_input_and_sign_flipped_quaternions():
    t = np.array([[1.0, 2.0, 3.0], [0.0, 0.0, 0.0]])
    q = np.array([[0.5, 0.5, 0.5, 0.5], [math.cos(0.3), 0.0, math.sin(0.3), 0.0]])
    e = pose_errors((t, -q), (t, q))
    np.testing.assert_allclose(e["rotation"], 0.0, atol=1e-5)
    np.testing.assert_allclose(e["translation"], 0.0, atol=1e-12)
    # 90 degrees about x as a quaternion, unnormalised, against identity
    q90 = np.array([[2.0, 2.0, 0.0, 0.0]])
    e = pose_errors((np.zeros((1, 3)), q90), (np.zeros((1, 3)), np.array([[1.0, 0, 0, 0]])))
    np.testing.assert_allclose(e["rotation"], [90.0], atol=1e-5)


def test_torch_and_mixed_forms():
    gt = torch.eye(4).repeat(2, 1, 1)
    pred = gt.clone()
    pred[:, 1, 3] = 0.5
    tq = (torch.zeros(2, 3), torch.tensor([[1.0, 0, 0, 0]] * 2))
    e = pose_errors(pred, tq)
    np.testing.assert_allclose(e["translation"], [0.5, 0.5], atol=1e-7)
    assert isinstance(e["rotation"], np.ndarray)


def test_missing_prediction_is_nan():
    gt = np.tile(np.eye(4), (2, 1, 1))
    pred = gt.copy()
    pred[1, 0, 3] = np.nan
    e = pose_errors(pred, gt)
    assert np.isnan(e["translation"][1]) and np.isnan(e["rotation"][1])
    assert e["translation"][0] == 0.0


def test_shape_errors_name_argument():
    with pytest.raises(ValueError, match="pred"):
        pose_errors(np.zeros((2, 3, 3)), np.zeros((2, 4, 4)))
    with pytest.raises(ValueError, match="different numbers"):
        pose_errors(np.tile(np.eye(4), (2, 1, 1)), np.tile(np.eye(4), (3, 1, 1)))
    with pytest.raises(ValueError, match=r"gt\[1\]"):
        pose_errors(np.tile(np.eye(4), (2, 1, 1)), (np.zeros((2, 3)), np.zeros((2, 3))))


def test_summarize_hand_made():
    # frame: (m, deg)
    te = np.array([0.01, 0.04, 0.2, 0.3, 0.45, 4.0, 6.0, np.nan])
    re = np.array([1.0, 6.0, 1.5, 3.0, 5.0, 9.0, 1.0, np.nan])
    s = summarize({"translation": te, "rotation": re})
    assert s.count == 8 and s.missing == 1
    finite_t = te[:7]
    finite_r = re[:7]
    assert s.median_translation == pytest.approx(np.median(finite_t))
    assert s.median_translation == pytest.approx(0.3)
    assert s.mean_translation == pytest.approx(finite_t.sum() / 7)
    assert s.median_rotation == pytest.approx(3.0)
    assert s.mean_rotation == pytest.approx(finite_r.sum() / 7)
    # (0.05, 5): frame 0 only (frame 1 has 6 deg)
    assert s.within["within_0.05m_5deg"] == pytest.approx(1 / 8)
    # (0.25, 2): frames 0, 2
    assert s.within["within_0.25m_2deg"] == pytest.approx(2 / 8)
    # (0.5, 5): frames 0, 2, 3, 4 (5.0 deg counts: <=)
    assert s.within["within_0.5m_5deg"] == pytest.approx(4 / 8)
    # (5, 10): frames 0..5
    assert s.within["within_5m_10deg"] == pytest.approx(6 / 8)
    assert [threshold_key(m, d) for m, d in THRESHOLDS] == [
        "within_0.05m_5deg", "within_0.25m_2deg", "within_0.5m_5deg", "within_5m_10deg"]
    flat = s.to_dict()  # the form of metrics.json, and back
    assert flat["median_translation"] == s.median_translation
    assert flat["within_0.5m_5deg"] == s.within["within_0.5m_5deg"]
    assert ErrorSummary.from_dict(flat) == s


def test_error_summary_reads_json_and_names_a_bad_key():
    s = summarize({"translation": np.full(2, np.nan), "rotation": np.full(2, np.nan)})
    flat = json.loads(json.dumps(to_json(s.to_dict())))  # NaN is written as null
    assert flat["median_translation"] is None
    back = ErrorSummary.from_dict(flat, "metrics.json")
    assert np.isnan(back.median_translation) and back.count == 2 and back.missing == 2
    flat["median_rotation"] = "3"
    with pytest.raises(ValueError, match=r"metrics.json: key 'median_rotation' is '3'"):
        ErrorSummary.from_dict(flat, "metrics.json")
    del flat["count"]
    with pytest.raises(ValueError, match="metrics.json: key 'count' is missing"):
        ErrorSummary.from_dict(flat, "metrics.json")
    with pytest.raises(ValueError, match="run.json: expected an object"):
        ErrorSummary.from_dict([1, 2], "run.json")




def test_summarize_errors():
    with pytest.raises(KeyError, match="rotation"):
        summarize({"translation": np.zeros(3)})
    with pytest.raises(ValueError, match="frames"):
        summarize({"translation": np.zeros(3), "rotation": np.zeros(2)})


def test_summarize_all_missing():
    s = summarize({"translation": np.full(2, np.nan), "rotation": np.full(2, np.nan)})
    assert np.isnan(s.median_translation) and s.within["within_5m_10deg"] == 0.0


def test_metrics_import_stays_light():
    import subprocess
    import sys

    code = ("import sys, org_pyg.eval, org_pyg.eval.metrics; "
            "print('matplotlib' in sys.modules)")
    out = subprocess.run([sys.executable, "-W", "ignore", "-c", code], capture_output=True,
                         text=True, check=True)
    assert out.stdout.strip() == "False"


def test_mean_pose_and_constant_pose_errors():
    """The mean camera centre and the sign-blind chordal mean orientation; the
    constant prediction's errors are measured against it."""
    from org_pyg.eval.metrics import constant_pose_errors, mean_pose
    from org_pyg.geometry import tq_to_matrix

    # +30 and -30 degrees about z (the second stored with the opposite sign), and the
    # identity twice: the mean orientation is the identity
    c, s = np.cos(np.pi / 12), np.sin(np.pi / 12)
    q = np.array([[c, 0, 0, s], [-c, 0, 0, s], [1, 0, 0, 0], [1, 0, 0, 0]])
    t = np.array([[0.0, 0, 0], [2, 0, 0], [0, 4, 0], [2, 4, 0]])
    T = np.asarray(tq_to_matrix(t, q))
    mt, mq = mean_pose(T)
    np.testing.assert_allclose(mt, [1.0, 2.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(abs(mq[0]), 1.0, atol=1e-9)
    e = constant_pose_errors(T, T)
    np.testing.assert_allclose(e["translation"], np.full(4, np.sqrt(5.0)), atol=1e-9)
    np.testing.assert_allclose(e["rotation"], [30.0, 30.0, 0.0, 0.0], atol=1e-6)
    moved = T.copy()
    moved[:, :3, 3] += [0.0, 0.0, 3.0]
    np.testing.assert_allclose(constant_pose_errors(T, moved)["translation"],
                               np.sqrt(5.0 + 9.0), atol=1e-9)
    with pytest.raises(ValueError, match="no poses"):
        mean_pose(np.zeros((0, 4, 4)))
