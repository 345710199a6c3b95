import os
import shutil

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from org_pyg.cli import main as cli_main
from org_pyg.data import Detections, RobotCar, collate, detection_path, save_npz
from org_pyg.data.datasets.robotcar import (ALIASES, BAYER_GBRG_TO_RGB, POSE_STATS,
                                            TRAVERSALS, Undistorter, demosaic,
                                            euler_to_rotation, interpolate_ins,
                                            prepare_robotcar, read_ins, resolve_traversals)
from org_pyg.geometry import matrix_to_pose6

from .fixtures import bayer_gbrg, make_robotcar, rotation

TRAIN = TRAVERSALS["full"]["train"]


def expected_poses(ins_rows, timestamps):
    """Independent ground truth: scipy's Slerp and numpy's interp over the good rows."""
    good = [r for r in ins_rows if r["ins_status"] == "INS_SOLUTION_GOOD"]
    t = np.array([r["timestamp"] for r in good], np.int64)
    t_rel = (t - t[0]).astype(np.float64)
    q_rel = (np.asarray(timestamps, np.int64) - t[0]).astype(np.float64)
    rots = Rotation.from_euler("ZYX", [[r["yaw"], r["pitch"], r["roll"]] for r in good])
    R = Slerp(t_rel, rots)(q_rel).as_matrix()
    out = np.tile(np.eye(4), (len(timestamps), 1, 1))
    out[:, :3, :3] = R
    for k, c in enumerate(("northing", "easting", "altitude")):
        out[:, k, 3] = np.interp(q_rel, t_rel, [r[c] for r in good])
    return out


@pytest.fixture
def car(tmp_path):
    info = make_robotcar(tmp_path, traversals=TRAIN, images=6)
    return tmp_path, info


def _ds(root, split="train", **kw):
    kw.setdefault("pixel_stats", None)
    return RobotCar(root, "full", split, **kw)


def test_euler_convention():
    for ypr in [(0.3, -0.2, 0.1), (3.0, 0.5, -1.2)]:
        np.testing.assert_allclose(euler_to_rotation(ypr[2], ypr[1], ypr[0]), rotation(*ypr),
                                   atol=1e-12)
        np.testing.assert_allclose(euler_to_rotation(ypr[2], ypr[1], ypr[0]),
                                   Rotation.from_euler("ZYX", ypr).as_matrix(), atol=1e-12)


def test_each_image_gets_the_pose_at_its_own_timestamp(car):
    root, info = car
    ds = _ds(root)
    assert ds.sequences == [TRAIN[0]] * 6 + [TRAIN[1]] * 6
    np.testing.assert_array_equal(ds.timestamps, np.concatenate(
        [info[t]["timestamps"] for t in TRAIN]))
    for k, trav in enumerate(TRAIN):
        ts = info[trav]["timestamps"]
        exp = expected_poses(info[trav]["ins"], ts)
        got = ds.poses[6 * k: 6 * k + 6]
        np.testing.assert_allclose(got[:, :3, 3], exp[:, :3, 3], rtol=0, atol=1e-6)
        np.testing.assert_allclose(got[:, :3, :3], exp[:, :3, :3], atol=1e-9)
        np.testing.assert_allclose(got[:, 3], [[0, 0, 0, 1]] * 6)
        # not shifted by one frame: the next frame's pose is far from this frame's
        shifted = expected_poses(info[trav]["ins"], ts[1:])
        assert np.all(np.linalg.norm(got[:-1, :3, 3] - shifted[:, :3, 3], axis=1) > 1.0)
        # image paths follow the timestamps, in file order
        assert ds.image_paths[6 * k: 6 * k + 6] == [
            str(root / trav / "stereo" / "centre" / f"{t}.png") for t in ts.tolist()]
    # poses are absolute UTM metres
    assert 5.7e6 < ds.poses[0, 0, 3] < 5.8e6 and 6.1e5 < ds.poses[0, 1, 3] < 6.3e5


def test_interpolation_skips_bad_rows_and_hits_rows_exactly(car):
    root, info = car
    trav = TRAIN[0]
    rows = info[trav]["ins"]
    ins = read_ins(root / trav / "gps" / "ins.csv")
    assert ins["ins_status"][3] == "INS_ALIGNMENT_COMPLETE"
    # between rows 2 and 4 (row 3 is not good): linear between 2 and 4
    t = rows[2]["timestamp"] + 30_000
    T = interpolate_ins(ins, np.array([t]), trav)[0]
    f = 30_000 / 100_000
    np.testing.assert_allclose(T[0, 3], (1 - f) * rows[2]["northing"] + f * rows[4]["northing"],
                               atol=1e-6)
    # exactly on a row, and on the first / last good rows
    last_good = max(i for i, r in enumerate(rows) if r["ins_status"] == "INS_SOLUTION_GOOD")
    for i in (0, 8, last_good):
        T = interpolate_ins(ins, np.array([rows[i]["timestamp"]]), trav)[0]
        np.testing.assert_allclose(T[:3, 3], [rows[i]["northing"], rows[i]["easting"],
                                              rows[i]["altitude"]], atol=1e-6)
        np.testing.assert_allclose(T[:3, :3], rotation(rows[i]["yaw"], rows[i]["pitch"],
                                                       rows[i]["roll"]), atol=1e-9)
    # the caller's timestamps are not modified
    ts = info[trav]["timestamps"].copy()
    interpolate_ins(ins, ts, trav)
    np.testing.assert_array_equal(ts, info[trav]["timestamps"])


def test_timestamp_outside_ins_range_is_an_error(car):
    root, info = car
    trav = TRAIN[1]
    ts_file = root / trav / "stereo.timestamps"
    last_good = max(r["timestamp"] for r in info[trav]["ins"]
                    if r["ins_status"] == "INS_SOLUTION_GOOD")
    ts_file.write_text(ts_file.read_text() + f"{last_good + 1} 3\n")
    with pytest.raises(ValueError, match=rf"RobotCar traversal {trav}: 1 image timestamp\(s\) "
                                         rf"outside .*e\.g\. {last_good + 1}"):
        _ds(root)
    ins = read_ins(root / trav / "gps" / "ins.csv")
    ins["ins_status"][:] = "INS_ALIGNMENT_COMPLETE"
    with pytest.raises(ValueError, match=r"has 0 INS_SOLUTION_GOOD rows"):
        interpolate_ins(ins, np.array([0]), trav)


def test_targets_use_full_route_stats(car):
    root, _ = car
    ds = _ds(root)
    st = POSE_STATS["full"]
    np.testing.assert_allclose(st.mean, [5735463.55, 620011.05, 104.42])
    np.testing.assert_allclose(st.std, [369.80, 265.42, 3.11])
    assert ds.pose_stats is st
    p6 = matrix_to_pose6(ds.poses)
    np.testing.assert_allclose(ds.targets[:, :3], (p6[:, :3] - st.mean) / st.std, atol=1e-5)
    np.testing.assert_allclose(ds.targets[:, 3:], p6[:, 3:], atol=1e-6)
    assert ds.stats_dir == root / "full"


def test_named_traversals_and_layouts(tmp_path):
    assert resolve_traversals("full", "test") == [ALIASES[f"FULL{i}"] for i in range(1, 6)]
    assert resolve_traversals("full", "test", "full3") == ["2014-11-25-09-18-32"]
    assert resolve_traversals("full", "train") == list(TRAIN)
    assert ALIASES == {"FULL1": "2014-12-09-13-21-02", "FULL2": "2014-12-12-10-45-15",
                       "FULL3": "2014-11-25-09-18-32", "FULL4": "2014-12-16-09-14-09",
                       "FULL5": "2015-10-30-13-52-14"}
    with pytest.raises(ValueError, match="unknown scene 'loop'"):
        resolve_traversals("loop", "train")
    # traversals under <root>/<scene>/ are found too
    make_robotcar(tmp_path / "full", traversals=(ALIASES["FULL2"],), images=3)
    ds = RobotCar(tmp_path, "full", "test", traversal="FULL2", pixel_stats=None)
    assert len(ds) == 3 and ds.sequences == [ALIASES["FULL2"]] * 3
    with pytest.raises(FileNotFoundError, match=rf"traversal folder not found: tried "
                                                rf".*{ALIASES['FULL1']}"):
        RobotCar(tmp_path, "full", "test", pixel_stats=None)


def test_demosaic_gbrg_recovers_colours():
    rng = np.random.default_rng(0)
    # a smooth colour image: demosaicing should recover it in the interior
    yy, xx = np.mgrid[0:32, 0:40]
    rgb = np.stack([60 + 3 * xx, 80 + 2 * yy, 200 - 2 * xx - yy], -1).astype(np.uint8)
    raw = bayer_gbrg(rgb)
    out = demosaic(raw)
    assert out.shape == (32, 40, 3) and out.dtype == np.uint8
    err = np.abs(out[2:-2, 2:-2].astype(int) - rgb[2:-2, 2:-2].astype(int))
    assert err.max() <= 2
    # constant colours exactly, and the other pattern codes get them wrong
    flat = np.empty((8, 8, 3), np.uint8)
    flat[:] = (200, 100, 30)
    np.testing.assert_array_equal(demosaic(bayer_gbrg(flat))[3, 3], [200, 100, 30])
    assert cv2.cvtColor(bayer_gbrg(flat), cv2.COLOR_BayerGB2RGB)[3, 3].tolist() == [30, 100, 200]
    assert BAYER_GBRG_TO_RGB == cv2.COLOR_BayerGR2RGB
    # 16-bit input stays 16-bit
    assert demosaic(bayer_gbrg(flat.astype(np.uint16) * 257)).dtype == np.uint16
    with pytest.raises(ValueError, match="single-channel"):
        demosaic(flat)
    del rng


def test_raw_images_are_demosaiced_on_reading(car):
    root, info = car
    ds = _ds(root, image_size=None, images="auto")  # no centre_processed/: raw
    img, graph, pose = ds[7]
    assert img.shape == (3, 12, 16)
    np.testing.assert_allclose(img[:, 6, 8].numpy(), np.array(info[TRAIN[1]]["colours"][1]) / 255,
                               atol=1e-6)
    # detection files are keyed on the processed path even when raw images are read
    assert ds.detection_paths[7] == str(detection_path(
        root / TRAIN[1] / "stereo" / "centre_processed" / f"{ds.timestamps[7]}.png"))
    save_npz(ds.detection_paths[7], Detections([[0.5, 0.5, 0.1, 0.1]] * 2, [0, 3], [0.9, 0.8],
                                               ["building", "bench"], (16, 12)))
    assert ds[7].graph.x.shape == (2, 5)
    images, batch, poses = collate([ds[i] for i in (6, 7)])
    assert images.shape == (2, 3, 12, 16) and batch.x.shape == (2, 5) and poses.shape == (2, 6)
    with pytest.raises(FileNotFoundError, match=r"processed image of frame 0 not found: "
                                                r".*centre_processed/\d+\.png \(expected an RGB "
                                                r"PNG written by `org-pyg prepare robotcar`\)"):
        _ds(root, images="processed")[0]
    # a partial download: missing raw images are left out on request, poses stay paired
    t = info[TRAIN[0]]["timestamps"]
    (root / TRAIN[0] / "stereo" / "centre" / f"{t[1]}.png").unlink()
    with pytest.raises(FileNotFoundError, match=rf"raw image not found: .*centre/{t[1]}\.png"):
        ds[1]
    with pytest.warns(UserWarning, match=rf"{TRAIN[0]}: left out 1 of 6 timestamps"):
        part = _ds(root, images="raw", skip_missing=True)
    assert len(part) == 11 and t[1] not in part.timestamps
    np.testing.assert_allclose(part.poses[1], ds.poses[2])
    kept = np.delete(t, 1)
    np.testing.assert_allclose(part.poses[:5, :3, 3],
                               expected_poses(info[TRAIN[0]]["ins"], kept)[:, :3, 3], atol=1e-6)


def test_prepare_writes_processed_images_and_resumes(car, capsys):
    root, info = car
    counts = prepare_robotcar(root, size=8, progress=False)
    assert counts == {"written": 12, "skipped_existing": 0, "missing": 0}
    for trav in TRAIN:
        for t, colour in zip(info[trav]["timestamps"].tolist(), info[trav]["colours"]):
            out = cv2.imread(str(root / trav / "stereo" / "centre_processed" / f"{t}.png"))
            assert out.shape == (8, 10, 3)  # 16x12 → short side 8, long int(8 * 16 / 12)
            np.testing.assert_array_equal(out[4, 5][::-1], colour)
    # no temporary files left
    assert not [p for p in (root / TRAIN[0] / "stereo" / "centre_processed").iterdir()
                if p.name.startswith(".")]
    # resumable: existing outputs are skipped, untouched
    out_dir = root / TRAIN[0] / "stereo" / "centre_processed"
    first = sorted(out_dir.iterdir())[0]
    os.utime(first, (1, 1))
    (sorted(out_dir.iterdir())[1]).unlink()
    counts = prepare_robotcar(root, traversals=[TRAIN[0]], size=8, progress=False)
    assert counts == {"written": 1, "skipped_existing": 5, "missing": 0}
    assert first.stat().st_mtime == 1
    # the dataset now reads the processed images (auto)
    ds = _ds(root, image_size=None)
    assert ds.image_paths[0].startswith(str(out_dir))
    assert ds[0][0].shape == (3, 8, 10)
    # the command line, with the default size 256
    shutil.rmtree(out_dir)
    assert cli_main(["prepare", "robotcar", "--root", str(root), "--traversal", TRAIN[0],
                     "--no-progress"]) == 0
    assert "written 6" in capsys.readouterr().out
    assert cv2.imread(str(first)).shape == (256, 341, 3)


def test_prepare_missing_raw_images(car, capsys):
    root, info = car
    t = info[TRAIN[0]]["timestamps"][2]
    (root / TRAIN[0] / "stereo" / "centre" / f"{t}.png").unlink()
    with pytest.raises(FileNotFoundError, match=rf"1 raw image\(s\) .* missing, e\.g\. "
                                                rf".*centre/{t}\.png"):
        prepare_robotcar(root, size=8, progress=False)
    assert not (root / TRAIN[0] / "stereo" / "centre_processed").exists()  # nothing written
    counts = prepare_robotcar(root, size=8, skip_missing=True, progress=False)
    assert counts == {"written": 11, "skipped_existing": 0, "missing": 1}
    assert cli_main(["prepare", "robotcar", "--root", str(root / "nowhere")]) == 1
    assert "RobotCar root not found" in capsys.readouterr().err


def test_undistortion_lookup_table(car, tmp_path):
    h, w = 12, 16
    img = np.random.default_rng(1).integers(0, 255, (h, w, 3), dtype=np.uint8)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    models = tmp_path / "models"
    models.mkdir()
    lut_path = models / "stereo_narrow_left_distortion_lut.bin"
    np.concatenate([xx.ravel(), yy.ravel()]).tofile(lut_path)
    np.testing.assert_array_equal(Undistorter(models)(img), img)  # identity table
    np.concatenate([(xx + 1).ravel(), yy.ravel()]).tofile(lut_path)
    shifted = Undistorter(lut_path)(img)  # output (r, c) samples input (r, c + 1)
    np.testing.assert_array_equal(shifted[:, :-1], img[:, 1:])
    with pytest.raises(ValueError, match=r"covers 192 pixels but the image is 8x4"):
        Undistorter(lut_path)(img[:4, :8])
    with pytest.raises(FileNotFoundError, match=r"camera model not found: .*nope"):
        Undistorter(tmp_path / "nope")
    # prepare applies it before resizing
    root, info = car
    prepare_robotcar(root, traversals=["2014-11-28-12-07-13"], camera_model=models, size=None,
                     progress=False)
    t = info[TRAIN[0]]["timestamps"][0]
    out = cv2.imread(str(root / TRAIN[0] / "stereo" / "centre_processed" / f"{t}.png"))
    assert out.shape == (12, 16, 3)
    np.testing.assert_array_equal(out[:, -1], 0)  # sampled outside the image: black


def test_errors_name_the_path(car):
    root, _ = car
    with pytest.raises(FileNotFoundError, match=r"RobotCar root not found: .*absent"):
        _ds(root / "absent")
    ins = root / TRAIN[0] / "gps" / "ins.csv"
    text = ins.read_text()
    ins.write_text(text.replace("northing", "north", 1))
    with pytest.raises(ValueError, match=r"ins\.csv: missing column\(s\) \['northing'\]"):
        _ds(root)
    lines = text.splitlines()
    lines[3] = lines[3].replace("INS_SOLUTION_GOOD,", "INS_SOLUTION_GOOD,", 1)
    parts = lines[3].split(",")
    parts[5] = "abc"
    lines[3] = ",".join(parts)
    ins.write_text("\n".join(lines) + "\n")
    with pytest.raises(ValueError, match=r"ins\.csv, line 4: field 'northing' is not a number"):
        _ds(root)
    ins.unlink()
    with pytest.raises(FileNotFoundError, match=r"INS file not found: .*gps/ins\.csv"):
        _ds(root)
    (root / TRAIN[1] / "stereo.timestamps").unlink()
    with pytest.raises(FileNotFoundError, match=r"timestamps file not found: .*stereo\.timestamps"):
        _ds(root, traversal=TRAIN[1])
    with pytest.raises(ValueError, match="images must be"):
        _ds(root, images="jpeg")
