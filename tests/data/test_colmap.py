"""The COLMAP dataset: a user's own scene from a reconstruction. Models are written
with pycolmap's own API from known camera-to-world poses, in binary and text form."""
import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

import pycolmap  # the dev extra installs it: no silent skip

from org_pyg import _optional
from org_pyg._errors import DataFileError
from org_pyg.cli import main as cli_main
from org_pyg.data.datasets import DATASETS, NAMES
from org_pyg.data.datasets.colmap import (CAMERA_MODELS, Colmap, camera_to_world, read_model,
                                          read_text_model)
from org_pyg.eval.align import umeyama

#: camera id → (model, params) at 32x24; one camera per handled model.
CAMERAS = {1: ("PINHOLE", [30.0, 31.0, 16.0, 12.0]),
           2: ("SIMPLE_PINHOLE", [28.0, 15.5, 11.5]),
           3: ("SIMPLE_RADIAL", [29.0, 16.2, 12.1, 0.01]),
           4: ("RADIAL", [27.0, 15.8, 11.9, 0.01, -0.002]),
           5: ("OPENCV", [26.0, 26.5, 16.1, 12.2, 0.01, -0.01, 0.001, 0.002])}
SIZE = (32, 24)


def random_rotation(rng):
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    return q * np.sign(np.linalg.det(q))


def make_project(root: Path, scene="lab", fmt="bin", seed=0, n=10, cameras=CAMERAS,
                 extra_images=("walk2/unposed.png",)):
    """``root/scene`` with images walk1/f0..f4.png and walk2/f5..f9.png (camera ids
    cycling through ``cameras``), a model with known camera-to-world poses in
    ``sparse/0`` and train / test splits; returns ``(scene_dir, {name: pose})``."""
    rng = np.random.default_rng(seed)
    scene_dir = root / scene
    rec = pycolmap.Reconstruction()
    for cid, (model, params) in cameras.items():
        rec.add_camera_with_trivial_rig(pycolmap.Camera(
            model=model, width=SIZE[0], height=SIZE[1], params=params, camera_id=cid))
    poses = {}
    for i in range(n):
        name = f"walk{1 + i // 5}/f{i}.png"
        T = np.eye(4)
        T[:3, :3] = random_rotation(rng)
        T[:3, 3] = rng.uniform(-3, 3, 3)
        poses[name] = T
        R_cw, t_cw = T[:3, :3].T, -T[:3, :3].T @ T[:3, 3]  # world-to-camera
        cid = list(cameras)[i % len(cameras)]
        rec.add_image_with_trivial_frame(pycolmap.Image(name=name, camera_id=cid, image_id=i + 1),
                                         pycolmap.Rigid3d(pycolmap.Rotation3d(R_cw), t_cw))
    model_dir = scene_dir / "sparse" / "0"
    model_dir.mkdir(parents=True)
    (rec.write_binary if fmt == "bin" else rec.write_text)(str(model_dir))
    for name in list(poses) + list(extra_images):
        path = scene_dir / "images" / name
        path.parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(path), rng.integers(0, 255, (SIZE[1], SIZE[0], 3), dtype=np.uint8))
    names = list(poses)
    (scene_dir / "train.txt").write_text("\n".join(names[:3] + names[5:8]) + "\n")
    (scene_dir / "test.txt").write_text("# held out\n" + "\n".join([names[4], names[3],
                                                                    names[9]]) + "\n")
    return scene_dir, poses


def colmap(root, split="train", **kw):
    return Colmap(root, "lab", split, image_size=None, pixel_stats=None, **kw)


def test_registered_under_its_name():
    assert "colmap" in NAMES and DATASETS["colmap"] is Colmap


@pytest.mark.parametrize("fmt", ["bin", "txt"])
def test_poses_are_camera_to_world(tmp_path, fmt):
    scene_dir, poses = make_project(tmp_path, fmt=fmt)
    for split in ("train", "test"):
        ds = colmap(tmp_path, split)
        want = np.stack([poses[n] for n in ds.names])
        np.testing.assert_allclose(ds.poses, want, rtol=0, atol=1e-9)
        assert ds.units == "model units" and ds.scale == 1.0


def test_camera_to_world_of_a_hand_made_pose():
    # 90° about z: world x -> camera y; the camera centre C maps to the origin
    q = [np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)]
    C = np.array([1.0, 2.0, 3.0])
    R = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1.0]])
    T = camera_to_world(q, -R @ C)
    np.testing.assert_allclose(T[:3, 3], C, atol=1e-12)
    np.testing.assert_allclose(T[:3, :3], R.T, atol=1e-12)


def test_text_reader_matches_pycolmap(tmp_path):
    scene_dir, _ = make_project(tmp_path, fmt="txt")
    mine, theirs = read_text_model(scene_dir / "sparse/0"), read_model(scene_dir / "sparse/0")
    assert sorted(mine) == sorted(theirs) and len(mine) == 10
    for name, a in mine.items():
        b = theirs[name]
        assert (a.image_id, a.camera) == (b.image_id, b.camera)
        np.testing.assert_allclose(camera_to_world(a.qvec, a.tvec),
                                   camera_to_world(b.qvec, b.tvec), atol=1e-12)
    assert {im.camera.model for im in mine.values()} == set(CAMERA_MODELS)


def test_intrinsics_per_camera_model(tmp_path):
    make_project(tmp_path)
    seen = set()
    for split in ("train", "test"):
        ds = colmap(tmp_path, split)
        for i, cam in enumerate(ds.cameras):
            model, p = CAMERAS[cam.camera_id]
            fx, fy, cx, cy = p[:4] if model in ("PINHOLE", "OPENCV") else (p[0], p[0], p[1], p[2])
            np.testing.assert_array_equal(ds.intrinsics(i), [[fx, 0, cx], [0, fy, cy], [0, 0, 1]])
            seen.add(model)
    assert seen == set(CAMERA_MODELS)


def test_splits_order_sequences_and_items(tmp_path):
    make_project(tmp_path)
    ds = colmap(tmp_path, "test")
    assert ds.names == ["walk1/f4.png", "walk1/f3.png", "walk2/f9.png"]
    assert ds.sequences == ["walk1", "walk1", "walk2"]
    assert ds.image_paths[0] == str(tmp_path / "lab/images/walk1/f4.png")
    image, graph, pose = ds[0]
    assert tuple(image.shape) == (3, SIZE[1], SIZE[0]) and graph.num_nodes == 0
    # without pose_stats.txt: normalised by the training split's mean / std
    train = colmap(tmp_path, "train")
    np.testing.assert_allclose(ds.pose_stats.mean, train.poses[:, :3, 3].mean(0), atol=1e-6)


def test_scale_from_the_argument_or_scale_txt(tmp_path):
    scene_dir, poses = make_project(tmp_path)
    plain = colmap(tmp_path)
    ds = colmap(tmp_path, scale=0.25)
    assert ds.units == "metres" and ds.scale == 0.25
    np.testing.assert_allclose(ds.poses[:, :3, 3], 0.25 * plain.poses[:, :3, 3], atol=1e-12)
    np.testing.assert_array_equal(ds.poses[:, :3, :3], plain.poses[:, :3, :3])
    (scene_dir / "scale.txt").write_text("# metres per model unit\n2.5\n")
    assert colmap(tmp_path).scale == 2.5 and colmap(tmp_path).units == "metres"
    assert colmap(tmp_path, scale=0.25).scale == 0.25  # the argument wins
    (scene_dir / "scale.txt").write_text("-1\n")
    with pytest.raises(DataFileError, match=r"scale\.txt: expected one positive number"):
        colmap(tmp_path)
    with pytest.raises(ValueError, match="positive"):
        colmap(tmp_path, scale=0)


def test_an_image_the_model_does_not_register(tmp_path):
    scene_dir, _ = make_project(tmp_path)
    (scene_dir / "test.txt").write_text("walk1/f3.png\nwalk2/unposed.png\n")
    with pytest.raises(DataFileError, match=r"test\.txt, line 2: image 'walk2/unposed\.png' is "
                                            r"not registered in the COLMAP model .*sparse/0"):
        colmap(tmp_path, "test")


def test_a_missing_image_file(tmp_path):
    scene_dir, _ = make_project(tmp_path)
    (scene_dir / "images/walk1/f1.png").unlink()
    with pytest.raises(FileNotFoundError, match=r"COLMAP image not found: .*walk1/f1\.png "
                                                r"\(image 'walk1/f1\.png' of .*train\.txt"):
        colmap(tmp_path)


def test_a_camera_model_not_handled(tmp_path):
    cams = {1: ("PINHOLE", [30.0, 31.0, 16.0, 12.0]),
            2: ("SIMPLE_RADIAL_FISHEYE", [30.0, 16.0, 12.0, 0.1])}
    make_project(tmp_path, cameras=cams)
    with pytest.raises(DataFileError, match=r"sparse/0: image 'walk1/f1\.png' has camera 2 of "
                                            r"model SIMPLE_RADIAL_FISHEYE, which is not handled"):
        colmap(tmp_path)


@pytest.mark.parametrize("fmt", ["bin", "txt"])
def test_an_empty_model(tmp_path, fmt):
    scene_dir, _ = make_project(tmp_path, fmt=fmt)
    shutil.rmtree(scene_dir / "sparse/0")
    (scene_dir / "sparse/0").mkdir()
    rec = pycolmap.Reconstruction()
    (rec.write_binary if fmt == "bin" else rec.write_text)(str(scene_dir / "sparse/0"))
    with pytest.raises(DataFileError, match=r"sparse/0: the COLMAP model registers no image"):
        colmap(tmp_path)
    shutil.rmtree(scene_dir / "sparse")
    with pytest.raises(FileNotFoundError, match=r"COLMAP model not found: .*sparse/0"):
        colmap(tmp_path)


def test_without_pycolmap(tmp_path, monkeypatch):
    monkeypatch.setattr(_optional, "_pycolmap", None)
    make_project(tmp_path / "b", fmt="bin")
    with pytest.raises(ImportError, match=r"pip install org_pyg\[colmap\]"):
        colmap(tmp_path / "b")
    _, poses = make_project(tmp_path / "t", fmt="txt")  # the text reader needs no pycolmap
    ds = colmap(tmp_path / "t")
    np.testing.assert_allclose(ds.poses, np.stack([poses[n] for n in ds.names]), atol=1e-9)


def test_prepare_colmap(tmp_path, capsys):
    scene_dir, poses = make_project(tmp_path)
    for f in ("train.txt", "test.txt"):
        (scene_dir / f).unlink()
    args = ["prepare", "colmap", "--root", str(tmp_path), "--scene", "lab", "--test-every", "4",
            "--scale", "0.5", "--size", "0", "--no-progress"]
    assert cli_main(args) == 0
    out = capsys.readouterr().out
    assert "10 registered images: 8 train, 2 test (poses in metres)" in out
    assert "1 of 11 images under images/ have no registered pose: walk2/unposed.png" in out
    names = sorted(poses)  # name order: f0, f1, ..., the 4th and 8th to test
    assert (scene_dir / "test.txt").read_text().split() == [names[3], names[7]]
    assert len((scene_dir / "train.txt").read_text().split()) == 8
    ds = Colmap(tmp_path, "lab", "train", image_size=None)  # reads the written stats
    assert ds.units == "metres"
    np.testing.assert_allclose(ds.pose_stats.mean, ds.poses[:, :3, 3].mean(0), atol=1e-5)
    assert (scene_dir / "stats.txt").is_file()
    # files exist: an error naming one, unless --overwrite
    assert cli_main(args) == 1
    assert "already exists" in capsys.readouterr().err
    assert cli_main(["prepare", "colmap", "--root", str(tmp_path), "--scene", "lab",
                     "--test-prefix", "walk2/", "--overwrite", "--no-progress"]) == 0
    assert (scene_dir / "test.txt").read_text().split() == [n for n in names if "walk2" in n]
    assert cli_main(["prepare", "colmap", "--root", str(tmp_path), "--scene", "lab"]) == 1
    assert "--test-every N or --test-prefix" in capsys.readouterr().err


@pytest.mark.slow  # 11 s on 2 cores
def test_trains_and_evaluates_from_a_config(tmp_path, capsys):
    from org_pyg.eval.prediction import format_summary
    from org_pyg.experiments.evaluate import evaluate
    from org_pyg.experiments.localize import pose_units
    from org_pyg.train.config import load_config
    from org_pyg.train.engine import train

    make_project(tmp_path / "data")
    overrides = [
        "dataset.name=colmap", f"dataset.root={tmp_path / 'data'}", "dataset.scene=lab",
        "dataset.image_size=24", "dataset.pixel_stats=imagenet", "dataset.val_split=test",
        "model.name=posenet", "model.kwargs.backbone=resnet18",
        "model.kwargs.feat_channels=16", "epochs=1", "batch_size=2", "progress=false",
        f"output={tmp_path / 'run'}", "eval.plot=false"]
    cfg = load_config(None, overrides)
    result = train(cfg)
    assert result["steps"] == 3 and np.isfinite(result["val"]["median_translation"])
    evaluation = evaluate(cfg, result["checkpoint"], split="test", progress=False)
    assert evaluation.frames == 3 and evaluation.info["units"] == "model units"
    saved = json.loads(Path(evaluation.paths["metrics"]).read_text())
    assert saved["units"] == "model units"
    assert "translations are in model units, not metres" in format_summary(evaluation)
    assert pose_units(cfg.dataset) == "model units"
    scaled = load_config(None, ["dataset.kwargs.scale=0.5", *overrides])
    assert pose_units(scaled.dataset) == "metres"


# --------------------------------------------------------------------------- real SfM
def run_sfm(images: Path, work: Path, K: np.ndarray) -> Path:
    """pycolmap's pipeline on the images alone (the camera known and fixed):
    SIFT, sequential matching, incremental mapping; returns the largest model's
    folder. One thread each: with two, the mapper's result moved with the thread
    schedule (a 15 cm median centre error in one run of several near 2 cm)."""
    work.mkdir(parents=True)
    db = work / "database.db"
    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = "PINHOLE"
    reader.camera_params = ",".join(str(v) for v in (K[0, 0], K[1, 1], K[0, 2], K[1, 2]))
    extract = pycolmap.FeatureExtractionOptions()
    extract.num_threads = 1
    pycolmap.extract_features(db, images, camera_mode=pycolmap.CameraMode.SINGLE,
                              reader_options=reader, extraction_options=extract,
                              device=pycolmap.Device.cpu)
    match = pycolmap.FeatureMatchingOptions()
    match.num_threads = 1
    pycolmap.match_sequential(db, matching_options=match, device=pycolmap.Device.cpu)
    opts = pycolmap.IncrementalPipelineOptions()
    opts.num_threads, opts.random_seed = 1, 0
    opts.ba_refine_focal_length = opts.ba_refine_extra_params = False
    opts.mapper.abs_pose_refine_focal_length = False
    (work / "sparse").mkdir()
    models = pycolmap.incremental_mapping(db, images, work / "sparse", options=opts)
    assert models, "pycolmap registered no image at all"
    best = max(models, key=lambda k: models[k].num_reg_images())
    return work / "sparse" / str(best)


@pytest.mark.slow  # about 20 s on 2 cores: rendering 160 frames, SfM on 40
def test_a_reconstruction_pycolmap_made_from_rendered_images(tmp_path, sfm_walk):
    """The first 40 frames of one walk of the synthetic scene (the `small` preset's
    160x120 frames, upscaled 2x: at 160x120 SIFT finds too little and the geometry
    is wrong), reconstructed by pycolmap from the images alone (the `sfm_walk`
    fixture), read by the dataset; its camera centres agree with the renderer's
    after a similarity alignment."""
    from org_pyg.data.datasets.colmap import prepare_colmap

    scene = tmp_path / "colmap" / "walk"
    shutil.copytree(sfm_walk["images"], scene / "images")
    shutil.copytree(sfm_walk["model"], scene / "sparse/0")
    truth, K = sfm_walk["truth"], sfm_walk["K"]
    report = prepare_colmap(scene.parent, "walk", test_every=5, image_size=None)
    registered = report["registered"]
    ds = [Colmap(scene.parent, "walk", s, image_size=None) for s in ("train", "test")]
    names = ds[0].names + ds[1].names
    centres = np.concatenate([d.poses[:, :3, 3] for d in ds])
    rots = np.concatenate([d.poses[:, :3, :3] for d in ds])
    gt = np.stack([truth[n] for n in names])
    s, R, t = umeyama(centres, gt[:, :3, 3])
    err = np.linalg.norm(s * centres @ R.T + t - gt[:, :3, 3], axis=1)
    cos = (np.einsum("nij,nij->n", gt[:, :3, :3], R @ rots) - 1) / 2  # trace(R_gtᵀ R R_c) - 1
    rot_err = np.degrees(np.arccos(np.clip(cos, -1, 1)))
    print(f"registered {registered}/40, centre error median {np.median(err):.4f} m max "
          f"{err.max():.4f} m, rotation median {np.median(rot_err):.2f} deg")
    # measured on an AMD EPYC (AVX2), pycolmap 4.2.1, one thread: 27 of 40 registered,
    # centres 2.4 cm median / 5.4 cm max after alignment, rotations 5.3° median, the
    # same in every run; the bounds leave margin for another pycolmap build
    assert registered >= 18 and len(report["unregistered"]) == 40 - registered
    assert np.median(err) < 0.10 and err.max() < 0.5
    assert np.median(rot_err) < 10
    np.testing.assert_allclose(ds[0].intrinsics(0), K, rtol=1e-9)
    assert ds[0].units == "model units" and {n.split("/")[0] for n in names} == {"seq-01"}
