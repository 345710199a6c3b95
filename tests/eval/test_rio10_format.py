import numpy as np
import pytest
import torch

from org_pyg.eval.rio10_format import (frame_name, parse_frame_name, read_poses,
                                       write_poses)
from org_pyg.geometry import tq_to_matrix


def _poses(n, seed=0):
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 0] < 0] *= -1
    t = rng.normal(size=(n, 3)) * 3
    return t, q


def test_round_trip_tq_is_exact(tmp_path):
    t, q = _poses(6)
    names = [frame_name("seq03_02", i * 5) for i in range(6)]
    path = tmp_path / "pred.txt"
    assert write_poses(path, names, (t, q)) == 6
    got_names, (t2, q2) = read_poses(path, as_matrix=False)
    assert got_names == names
    np.testing.assert_array_equal(t2, t)
    np.testing.assert_array_equal(q2, q)
    first = path.read_text().splitlines()[0].split()
    assert first[0] == "seq03_02/frame-000000" and len(first) == 8
    assert float(first[1]) == q[0, 0] and float(first[5]) == t[0, 0]  # qw ... then tx


def test_round_trip_matrices(tmp_path):
    t, q = _poses(4, seed=1)
    T = tq_to_matrix(t, q)
    names = [f"seq01_02/frame-{i:06d}" for i in range(4)]
    write_poses(tmp_path / "a.txt", names, torch.from_numpy(T))
    got_names, T2 = read_poses(tmp_path / "a.txt")
    assert got_names == names and T2.shape == (4, 4, 4)
    np.testing.assert_allclose(T2, T, atol=1e-12)


def test_hand_written_line(tmp_path):
    path = tmp_path / "gt.txt"
    # 90 degrees about z, camera at (1, 2, 3); blank and comment lines are skipped
    path.write_text("# header\n\nseq02_02/frame-000010 0.70710678 0 0 0.70710678 1 2 3\n")
    names, T = read_poses(path)
    assert names == ["seq02_02/frame-000010"]
    np.testing.assert_allclose(T[0, :3, 3], [1, 2, 3])
    np.testing.assert_allclose(T[0, :3, :3], [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-7)


def test_missing_predictions_are_skipped(tmp_path):
    t, q = _poses(3, seed=2)
    T = tq_to_matrix(t, q)
    T[1] = np.nan
    names = [f"seq01_02/frame-{i:06d}" for i in range(3)]
    assert write_poses(tmp_path / "p.txt", names, T) == 2
    assert read_poses(tmp_path / "p.txt")[0] == [names[0], names[2]]
    with pytest.raises(ValueError, match="seq01_02/frame-000001"):
        write_poses(tmp_path / "q.txt", names, T, skip_missing=False)


@pytest.mark.parametrize("line,match", [
    ("seq01_02/frame-000000 1 0 0 0 1 2", "expected 8 fields"),
    ("seq01_02/frame-000000 1 0 0 0 1 2 x", "could not parse"),
    ("seq01_02/frame-000000 1 0 0 0 1 2 inf", "non-finite"),
    ("seq01_02/frame-000000 0 0 0 0 1 2 3", "quaternion"),
    ("frame-000000 1 0 0 0 1 2 3", "frame name"),
    ("seq01_02/frame-000001 1 0 0 0 1 2 3", "already given on line 2"),
])
def test_malformed_lines_name_file_and_line(tmp_path, line, match):
    path = tmp_path / "bad.txt"
    path.write_text("seq01_02/frame-000099 1 0 0 0 0 0 0\nseq01_02/frame-000001 1 0 0 0 0 0 0\n"
                    f"{line}\n")
    with pytest.raises(ValueError, match=match) as info:
        read_poses(path)
    assert f"{path}, line 3" in str(info.value)


def test_file_and_argument_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.txt"):
        read_poses(tmp_path / "nope.txt")
    t, q = _poses(2)
    with pytest.raises(ValueError, match="names has 1"):
        write_poses(tmp_path / "x.txt", ["seq01_02/frame-000000"], (t, q))
    with pytest.raises(ValueError, match=r"names\[1\]"):
        write_poses(tmp_path / "x.txt", ["seq01_02/frame-000000", "bad"], (t, q))
    with pytest.raises(ValueError, match=r"repeats names\[0\]"):
        write_poses(tmp_path / "x.txt", ["seq01_02/frame-000000"] * 2, (t, q))
    with pytest.raises(ValueError, match="poses"):
        write_poses(tmp_path / "x.txt", ["seq01_02/frame-000000"], np.zeros((1, 3, 3)))


def test_frame_names():
    assert frame_name("seq01_02", 7) == "seq01_02/frame-000007"
    assert frame_name("seq10_01", "frame-000123.color.jpg") == "seq10_01/frame-000123"
    assert parse_frame_name("seq10_01/frame-000123") == ("seq10_01", 123)
    with pytest.raises(ValueError):
        frame_name("seq1_2", 0)
    with pytest.raises(ValueError):
        parse_frame_name("seq01_02/frame-12")
