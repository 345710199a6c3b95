"""The synthetic scene: rasteriser, determinism, poses vs detections, the 7-Scenes
layout, the appearance shift and the build cache."""
import json
import math
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from org_pyg.data import FilterClasses, SevenScenes, load_npz
from org_pyg.data.datasets import synthetic as syn
from org_pyg.data.datasets.synthetic.render import (Camera, Lighting, box_mesh, concat_meshes,
                                                    prism_mesh, rasterize, shade)
from org_pyg.data.datasets.synthetic import (CLASS_NAMES, SCENE, SyntheticScene,
                                             build_synthetic, camera_rotation, read_metadata,
                                             visible_boxes)
from org_pyg.data.datasets.synthetic import build as syn_build
from org_pyg.geometry import matrix_to_pose6

pytestmark = pytest.mark.filterwarnings("ignore::UserWarning")


# --------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def builds(tmp_path_factory):
    base = tmp_path_factory.mktemp("synthetic")
    t0 = time.perf_counter()
    noisy = build_synthetic("tiny", 0, root=base / "noisy")
    elapsed = time.perf_counter() - t0
    clean = build_synthetic("tiny", 0, root=base / "clean", detection_noise=False)
    return {"noisy": noisy, "clean": clean, "base": base, "seconds": elapsed}


def frames_of(root):
    """[(seq, frame id, stem path)] of all frames of a build, in file order."""
    scene = Path(root) / SCENE
    out = []
    for seq_dir in sorted(p for p in scene.iterdir() if p.is_dir() and p.suffix != ".npz"):
        for png in sorted(seq_dir.glob("frame-*.color.png")):
            fid = int(png.name[6:12])
            out.append((seq_dir.name, fid, seq_dir / png.name[: -len(".color.png")]))
    return out


def read_pose(stem):
    return np.loadtxt(f"{stem}.pose.txt").reshape(4, 4)


def project_corners(corners, pose, K):
    """Pixel box [x0, y0, x1, y1] of world corners [8, 3], None if any is behind."""
    pc = (corners - pose[:3, 3]) @ pose[:3, :3]
    if np.any(pc[:, 2] <= 1e-3):
        return None
    u = K[0, 0] * pc[:, 0] / pc[:, 2] + K[0, 2]
    v = K[1, 1] * pc[:, 1] / pc[:, 2] + K[1, 2]
    return np.array([u.min(), v.min(), u.max(), v.max()])


def pixel_boxes(det):
    w, h = det.image_size
    b = det.boxes.astype(np.float64) * np.array([w, h, w, h])
    return np.stack([b[:, 0] - b[:, 2] / 2, b[:, 1] - b[:, 3] / 2, b[:, 0] + b[:, 2] / 2,
                     b[:, 1] + b[:, 3] / 2], axis=1)


def iou(a, b):
    x0, y0 = np.maximum(a[0], b[0]), np.maximum(a[1], b[1])
    x1, y1 = np.minimum(a[2], b[2]), np.minimum(a[3], b[3])
    inter = max(0.0, x1 - x0) * max(0.0, y1 - y0)
    area = lambda r: (r[2] - r[0]) * (r[3] - r[1])  # noqa: E731
    return inter / (area(a) + area(b) - inter)


# --------------------------------------------------------------------------- rasteriser
def _look(position, heading, pitch=0.0):
    T = np.eye(4)
    T[:3, :3] = camera_rotation(heading, pitch, 0.0)
    T[:3, 3] = position
    return T


def test_camera_rotation_axes():
    R = camera_rotation(0.0, 0.0, 0.0)  # looking along +x, z up
    np.testing.assert_allclose(R[:, 2], [1, 0, 0], atol=1e-12)   # optical axis
    np.testing.assert_allclose(R[:, 0], [0, -1, 0], atol=1e-12)  # right
    np.testing.assert_allclose(R[:, 1], [0, 0, -1], atol=1e-12)  # down
    assert np.isclose(np.linalg.det(camera_rotation(1.0, -0.3, 0.2)), 1.0)


def test_rasterizer_depth_and_occlusion():
    cam = Camera.centred(64, 48, 0.8)
    near = box_mesh((3.0, 0.0, 0.0), (1.0, 0.6, 0.6), obj=0)     # front face at x = 2.5
    far = box_mesh((6.0, 0.0, 0.0), (1.0, 8.0, 2.0), obj=1)      # front face at x = 5.5
    mesh = concat_meshes([far, near])
    r = rasterize(mesh, _look((0, 0, 0), 0.0), cam)
    ids = r.objects(mesh)
    assert ids[24, 32] == 0 and np.isclose(r.depth[24, 32], 2.5, atol=1e-5)
    assert ids[24, 2] == 1 and np.isclose(r.depth[24, 2], 5.5, atol=1e-5)
    # the near box's silhouette: half-width 0.3 m at 2.5 m -> 0.3 / 2.5 * f px; a
    # pixel is drawn when its centre is covered
    cols = np.flatnonzero((ids == 0).any(axis=0))
    half = 0.3 / 2.5 * cam.fx
    centres = np.arange(64) + 0.5
    assert cols.tolist() == np.flatnonzero(np.abs(centres - 32) <= half).tolist()
    assert np.isinf(r.depth).sum() > 0  # background outside the far box
    img = shade(r, mesh, Lighting())
    assert img.shape == (48, 64, 3) and np.all(img[np.isinf(r.depth)] == 0)


def test_rasterizer_clips_near_plane_and_culls_back_faces():
    cam = Camera.centred(40, 30)
    room = box_mesh((0, 0, 0), (10, 10, 10), inward=True, obj=-1)
    inside_box = box_mesh((0, 0, 0), (0.2, 0.2, 0.2), obj=3)   # camera inside it: culled
    mesh = concat_meshes([room, inside_box])
    r = rasterize(mesh, _look((0, 0, 0), 0.4, 0.1), cam)
    assert np.all(r.face >= 0) and np.all(r.objects(mesh) == -1)
    cyl = prism_mesh((2, 0, -0.5), 0.3, 0.3, 1.0, 12, obj=0)
    r = rasterize(cyl, _look((0, 0, 0), 0.0), cam)
    assert np.isclose(r.depth[r.face >= 0].min(), 1.7, atol=0.02)


def test_visible_boxes_from_ids():
    ids = np.full((6, 8), -1)
    ids[1:3, 2:5] = 0
    ids[4, 7] = 2
    boxes, which = visible_boxes(ids, 3, min_pixels=1)
    assert which.tolist() == [0, 2]
    np.testing.assert_allclose(boxes[0], [3.5 / 8, 2 / 6, 3 / 8, 2 / 6], atol=1e-6)
    boxes, which = visible_boxes(ids, 3, min_pixels=2)
    assert which.tolist() == [0]


# --------------------------------------------------------------------------- the build
def test_tiny_is_fast_and_seven_scenes_reads_it(builds):
    assert builds["seconds"] < 6.0, "the tiny preset should build in about a second"
    root = builds["noisy"]
    meta = read_metadata(root)
    train = SevenScenes(root, SCENE, "train", image_size=None, detections="required")
    test = SevenScenes(root, SCENE, "test", image_size=None, detections="required")
    cfg = syn.PRESETS["tiny"]
    assert len(train) == cfg.train_sequences * cfg.frames
    assert len(test) == cfg.test_sequences * cfg.frames
    assert sorted(set(train.sequences)) == meta["sequences"]["train"] == ["seq-01", "seq-02"]
    assert sorted(set(test.sequences)) == meta["sequences"]["test"] == ["seq-03"]
    img, graph, pose = train[5]
    assert tuple(img.shape) == (3, cfg.height, cfg.width)
    assert graph.x.shape[1] == 5 and graph.num_nodes > 0
    assert set(graph.class_names) <= set(CLASS_NAMES)
    assert graph.image_size == (cfg.width, cfg.height)
    # targets: normalised by the written pose stats, read back from the file
    p6 = np.asarray(matrix_to_pose6(train.poses[5]))
    np.testing.assert_allclose(pose[:3].numpy(), (p6[:3] - train.pose_stats.mean)
                               / train.pose_stats.std, atol=1e-5)
    assert np.all(np.abs(train.targets[:, :3].mean(0)) < 1e-4)
    # pixel stats from the training split's images
    imgs = np.stack([cv2.imread(p)[..., ::-1] for p in train.image_paths]) / 255.0
    np.testing.assert_allclose(train.pixel_stats.mean, imgs.reshape(-1, 3).mean(0), atol=1e-6)
    np.testing.assert_allclose(train.pixel_stats.var, imgs.reshape(-1, 3).var(0), atol=1e-6)
    # metadata
    assert meta["class_names"] == list(CLASS_NAMES) and meta["seed"] == 0
    assert meta["preset"] == "tiny" and meta["format_version"] == syn.FORMAT_VERSION
    assert meta["intrinsics"]["fx"] == 0.8 * cfg.width
    assert cfg.num_objects >= len(meta["objects"]) >= 20
    assert len({o["class"] for o in meta["objects"]}) == 10


def test_deterministic_for_a_seed(builds, tmp_path):
    again = build_synthetic("tiny", 0, root=tmp_path / "again")
    a, b = frames_of(builds["noisy"]), frames_of(again)
    assert [(s, f) for s, f, _ in a] == [(s, f) for s, f, _ in b]
    for (_, _, sa), (_, _, sb) in zip(a, b):
        for suffix in (".color.png", ".depth.png", ".pose.txt"):
            assert Path(f"{sa}{suffix}").read_bytes() == Path(f"{sb}{suffix}").read_bytes()
    for name in ("pose_stats.txt", "stats.txt", "synthetic.json"):
        assert (builds["noisy"] / SCENE / name).read_bytes() == \
            (again / SCENE / name).read_bytes()
    da = SevenScenes(builds["noisy"], SCENE, "test", detections="required")
    db = SevenScenes(again, SCENE, "test", detections="required")
    for i in range(len(da)):
        assert da.detections_of(i, (80, 60)) == db.detections_of(i, (80, 60))

    other = build_synthetic("tiny", 1, root=tmp_path / "other")
    pa = read_pose(a[0][2])
    pb = read_pose(frames_of(other)[0][2])
    assert not np.allclose(pa, pb)
    assert read_metadata(other)["objects"] != read_metadata(again)["objects"]


def test_boxes_are_projections_of_visible_objects(builds):
    """Exact detections: every box lies inside the projection of the 3-D box of an
    object of its class, equals the box of that object's visible pixels in a fresh
    render, and unoccluded box-shaped objects fill their projection."""
    root = builds["clean"]
    meta = read_metadata(root)
    objects = np.load(root / SCENE / "objects.npz")
    ds = SyntheticScene(root, "tiny", 0, "train", options={"detection_noise": False})
    K, world = ds.intrinsics(), ds.world
    W, H = meta["intrinsics"]["width"], meta["intrinsics"]["height"]
    checked = tight = 0
    for seq, fid, stem in frames_of(root):
        pose = read_pose(stem)
        det = load_npz(root / SCENE / f"{seq}.npz" / f"frame-{fid:06d}.color.npz")
        assert det.image_size == (W, H)
        assert np.all(det.scores == 1.0)
        corners = np.concatenate([objects["static_corners"],
                                  objects[f"{seq}.dynamic_corners"][fid]])
        classes = np.concatenate([objects["static_class_ids"],
                                  objects[f"{seq}.dynamic_class_ids"]])
        render = world.render(seq, fid)
        ref_boxes, ref_ids = visible_boxes(render.objects, len(classes),
                                           max(4, math.ceil(0.002 * W * H)))
        np.testing.assert_allclose(det.boxes, ref_boxes, atol=1e-6)  # float32 pixels on disk
        np.testing.assert_array_equal(det.class_ids, classes[ref_ids])
        assert det.class_names == [CLASS_NAMES[c] for c in classes[ref_ids]]
        for box, obj in zip(pixel_boxes(det), ref_ids):
            proj = project_corners(corners[obj], pose, K)
            if proj is None:
                continue
            lim = np.clip(proj, [0, 0, 0, 0], [W, H, W, H])
            # pixels whose centres the projection covers: at most half a pixel out
            tol = 0.5 + 1e-4
            assert box[0] >= lim[0] - tol and box[1] >= lim[1] - tol
            assert box[2] <= lim[2] + tol and box[3] <= lim[3] + tol
            checked += 1
            # a crate (a plain box) fully in view and not occluded: tight fit
            visible = (render.objects == obj).sum()
            inside = np.all(proj >= 0) and proj[2] <= W and proj[3] <= H
            if CLASS_NAMES[classes[obj]] == "crate" and inside and visible > 30:
                if iou(box, proj) > 0.6:
                    tight += 1
    assert checked > 100
    assert tight >= 1


def test_depth_back_projects_into_the_room(builds):
    root = builds["noisy"]
    meta = read_metadata(root)
    Lx, Ly, Lz = meta["world"]["room"]
    i = meta["intrinsics"]
    for seq, fid, stem in frames_of(root)[::5]:
        depth = cv2.imread(f"{stem}.depth.png", cv2.IMREAD_UNCHANGED)
        assert depth.dtype == np.uint16 and depth.shape == (i["height"], i["width"])
        assert np.all(depth > 0) and np.all(depth < 65535)  # closed room: all valid
        z = depth / 1000.0
        u = (np.arange(i["width"]) + 0.5 - i["cx"]) / i["fx"]
        v = (np.arange(i["height"]) + 0.5 - i["cy"]) / i["fy"]
        pc = np.stack([u[None] * z, v[:, None] * z, z], -1)
        pose = read_pose(stem)
        pw = pc @ pose[:3, :3].T + pose[:3, 3]
        tol = 0.002  # millimetre depth quantisation
        assert pw[..., 0].min() > -tol and pw[..., 0].max() < Lx + tol
        assert pw[..., 1].min() > -tol and pw[..., 1].max() < Ly + tol
        assert pw[..., 2].min() > -tol and pw[..., 2].max() < Lz + tol


def test_noisy_detections_statistics(builds):
    """Match noisy boxes to the exact ones of the same seed: the miss rate, jitter
    and false-positive rate are those configured."""
    cfg = syn.PRESETS["tiny"]
    clean, noisy = builds["clean"], builds["noisy"]
    n_true = n_matched = n_false = 0
    offsets, scales = [], []
    frames = frames_of(clean)
    for seq, fid, _ in frames:
        rel = Path(SCENE) / f"{seq}.npz" / f"frame-{fid:06d}.color.npz"
        a, b = load_npz(clean / rel), load_npz(noisy / rel)
        assert np.all((b.scores >= 0.3) & (b.scores <= 1.0))
        assert np.all(np.diff(b.scores) <= 0)  # sorted by score
        pa, pb = pixel_boxes(a), pixel_boxes(b)
        used = set()
        for j in range(len(b)):
            best, bi = 0.5, None
            for i in range(len(a)):
                if i in used or a.class_ids[i] != b.class_ids[j]:
                    continue
                o = iou(pa[i], pb[j])
                if o > best:
                    best, bi = o, i
            if bi is None:
                n_false += 1
                continue
            used.add(bi)
            n_matched += 1
            if a.boxes[bi, 2] > 0.1 and 0.05 < a.boxes[bi, 0] < 0.95:
                offsets.append((b.boxes[j, 0] - a.boxes[bi, 0]) / a.boxes[bi, 2])
                scales.append(np.log(b.boxes[j, 2] / a.boxes[bi, 2]))
        n_true += len(a)
    miss = 1 - n_matched / n_true
    assert n_true > 150
    assert abs(miss - cfg.miss_rate) < 0.06, miss
    assert abs(n_false / len(frames) - cfg.false_positive_rate) < 0.25
    assert 0.02 < np.std(offsets) < 0.07 and abs(np.mean(offsets)) < 0.02
    assert 0.02 < np.std(scales) < 0.08


def test_test_split_looks_different_same_layout(builds):
    root = builds["noisy"]
    train = SevenScenes(root, SCENE, "train", image_size=None, pixel_stats=None)
    test = SevenScenes(root, SCENE, "test", image_size=None, pixel_stats=None)
    images = {name: np.stack([ds.read_image(i) for i in range(len(ds))]).astype(np.float64)
              for name, ds in (("train", train), ("test", test))}
    mean = {k: v.reshape(-1, 3).mean(0) for k, v in images.items()}
    contrast = {k: np.mean([im.std() for im in v]) for k, v in images.items()}
    # warm key light, bluish ambient, fog and blur: channel balance and contrast shift
    assert np.abs(mean["test"] - mean["train"]).max() > 5
    assert (mean["test"][2] / mean["test"][0]) > (mean["train"][2] / mean["train"][0]) + 0.02
    assert contrast["test"] < 0.85 * contrast["train"]
    # the same view under both appearances: other pixels, the same objects and boxes
    world = SyntheticScene(root, "tiny", 0, "train").world
    a = world.render("seq-01", 4, syn.TRAIN_APPEARANCE)
    b = world.render("seq-01", 4, syn.TEST_APPEARANCE)
    assert np.array_equal(a.objects, b.objects) and np.array_equal(a.depth, b.depth)
    assert np.abs(a.colour.astype(int) - b.colour.astype(int)).mean() > 15
    # one world: the same static layout for both splits, more dynamic objects in test
    meta = read_metadata(root)
    assert set(meta["sequences"]["train"]).isdisjoint(meta["sequences"]["test"])
    assert len(meta["dynamic_objects"]["seq-03"]) > len(meta["dynamic_objects"]["seq-01"])
    # train and test trajectories differ but cover the same part of the room
    ta, tb = train.poses[:, :3, 3], test.poses[:, :3, 3]
    assert np.min(np.linalg.norm(ta[:, None] - tb[None], axis=-1)) > 1e-3
    assert np.all(np.abs(tb.mean(0) - ta.mean(0)) < 2.0)


def test_filter_classes_drops_dynamic_objects(builds):
    ds = SyntheticScene(builds["noisy"], "tiny", 0, "test", image_size=None)
    names = [n for i in range(len(ds)) for n in ds[i].graph.class_names]
    assert "person" in names
    flt = SyntheticScene(builds["noisy"], "tiny", 0, "test", image_size=None,
                         transform=FilterClasses(drop=["person", "car"]))
    kept = [flt[i].graph for i in range(len(flt))]
    assert all(not ({"person", "car"} & set(g.class_names)) for g in kept)
    assert sum(g.num_nodes for g in kept) == sum(n not in ("person", "car") for n in names)
    assert all(g.x[:, 4].max() < 10 for g in kept if g.num_nodes)


# --------------------------------------------------------------------------- cache
def test_cache_is_reused(tmp_path, monkeypatch):
    monkeypatch.setenv("ORG_PYG_CACHE", str(tmp_path / "cache"))
    root = build_synthetic("tiny", 3)
    assert root == tmp_path / "cache" / "synthetic" / "tiny-3"
    marker = root / syn.COMPLETE_FILE
    frame = root / SCENE / "seq-01" / "frame-000000.color.png"
    stamps = (marker.stat().st_mtime_ns, frame.stat().st_mtime_ns)
    calls = []
    monkeypatch.setattr(syn.SyntheticWorld, "render",
                        lambda *a, **k: calls.append(1) or (_ for _ in ()).throw(AssertionError))
    assert build_synthetic("tiny", 3) == root
    ds = SyntheticScene(preset="tiny", seed=3, split="train")
    assert ds.root == root and not calls
    assert (marker.stat().st_mtime_ns, frame.stat().st_mtime_ns) == stamps
    # other options: another folder
    assert syn.build_name("tiny", 3, miss_rate=0.2).startswith("tiny-3-")
    # a cached build of an older format is replaced without asking
    monkeypatch.undo()
    monkeypatch.setenv("ORG_PYG_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(syn_build, "FORMAT_VERSION", syn.FORMAT_VERSION + 1)
    assert build_synthetic("tiny", 3) == root
    assert syn.read_complete(root)["format_version"] == syn_build.FORMAT_VERSION
    assert marker.stat().st_mtime_ns != stamps[0]


def test_interrupted_build_is_redone(tmp_path, monkeypatch):
    root = tmp_path / "scene"
    original = syn.SyntheticWorld.render
    count = []

    def failing(self, seq, frame):
        count.append(1)
        if len(count) > 5:
            raise KeyboardInterrupt
        return original(self, seq, frame)

    monkeypatch.setattr(syn.SyntheticWorld, "render", failing)
    with pytest.raises(KeyboardInterrupt):
        build_synthetic("tiny", 0, root=root)
    assert not root.exists()
    assert list(tmp_path.iterdir()) == []  # no temporary folder left behind
    monkeypatch.setattr(syn.SyntheticWorld, "render", original)
    # a folder without the marker (e.g. copied half-way) is rebuilt, not used
    (root / SCENE).mkdir(parents=True)
    (root / SCENE / "stale.txt").write_text("half")
    with pytest.raises(FileNotFoundError, match="COMPLETE"):
        SyntheticScene(root, "tiny", 0, build=False)
    build_synthetic("tiny", 0, root=root)
    assert syn.read_complete(root)["seed"] == 0
    assert not (root / SCENE / "stale.txt").exists()
    assert len(SevenScenes(root, SCENE, "train")) == 24


def test_refuses_to_replace_other_folders(tmp_path):
    other = tmp_path / "mine"
    other.mkdir()
    (other / "notes.txt").write_text("keep me")
    with pytest.raises(FileExistsError, match="refusing"):
        build_synthetic("tiny", 0, root=other)
    assert (other / "notes.txt").read_text() == "keep me"
    root = build_synthetic("tiny", 0, root=tmp_path / "b")
    with pytest.raises(FileExistsError, match="overwrite"):
        build_synthetic("tiny", 1, root=root)
    with pytest.raises(ValueError, match="unknown synthetic scene option"):
        build_synthetic("tiny", 0, root=tmp_path / "c", bogus=1)
    with pytest.raises(ValueError, match="preset"):
        build_synthetic("huge", 0, root=tmp_path / "d")
    before = (root / syn.COMPLETE_FILE).stat().st_mtime_ns
    build_synthetic("tiny", 1, root=root, overwrite=True)
    assert syn.read_complete(root)["seed"] == 1
    assert (root / syn.COMPLETE_FILE).stat().st_mtime_ns != before


def test_write_stats_recomputes_the_same_files(tmp_path):
    root = build_synthetic("tiny", 2, root=tmp_path / "s")
    scene = root / SCENE
    before = {n: np.loadtxt(scene / n) for n in ("pose_stats.txt", "stats.txt")}
    with pytest.raises(FileExistsError):
        SyntheticScene.write_stats(root)
    SyntheticScene.write_stats(root, overwrite=True, image_size=None)
    for name, rows in before.items():
        np.testing.assert_allclose(np.loadtxt(scene / name), rows, rtol=1e-6, atol=1e-9)


def test_synth_command(tmp_path, capsys):
    from org_pyg.cli import main

    assert main(["synth", "--preset", "tiny", "--root", str(tmp_path / "s"),
                 "--no-noise"]) == 0
    assert str(tmp_path / "s") in capsys.readouterr().out
    assert json.loads((tmp_path / "s" / syn.COMPLETE_FILE).read_text())["config"][
        "detection_noise"] is False


# --------------------------------------------------------------------------- the two test splits
def test_in_distribution_and_shifted_splits(builds):
    root = builds["noisy"]
    cfg = syn.PRESETS["tiny"]
    meta = read_metadata(root)
    ind = SevenScenes(root, SCENE, "in_distribution", image_size=None, pixel_stats=None,
                      detections="required")
    shifted = SevenScenes(root, SCENE, "shifted", image_size=None, pixel_stats=None)
    test = SevenScenes(root, SCENE, "test", image_size=None, pixel_stats=None)
    train = SevenScenes(root, SCENE, "train", image_size=None, pixel_stats=None)
    assert len(ind) == cfg.in_distribution_sequences * cfg.frames
    # `test` is the shifted split under its 7-Scenes name
    assert shifted.image_paths == test.image_paths
    assert meta["sequences"]["shifted"] == meta["sequences"]["test"]
    seqs = {name: set(meta["sequences"][name]) for name in ("train", "in_distribution",
                                                             "shifted")}
    assert seqs["in_distribution"] == set(ind.sequences)
    assert not seqs["in_distribution"] & (seqs["train"] | seqs["shifted"])
    # held-out walks: new poses, under the training appearance and dynamic density
    assert not any(np.allclose(p, q) for p in ind.poses for q in train.poses)
    world = SyntheticScene(root, "tiny", 0, "train").world
    (ind_seq,) = seqs["in_distribution"]
    assert world.appearance("in_distribution") is syn.TRAIN_APPEARANCE
    assert world.appearance("shifted") is world.appearance("test") is syn.TEST_APPEARANCE
    stored = ind.read_image(3)
    assert np.array_equal(stored, world.render(ind_seq, 3, syn.TRAIN_APPEARANCE).colour)
    assert not np.array_equal(stored, world.render(ind_seq, 3, syn.TEST_APPEARANCE).colour)
    dyn = meta["dynamic_objects"]
    assert len(dyn[ind_seq]) == sum(cfg.train_dynamic) < sum(cfg.test_dynamic)
    img, graph, pose = ind[0]
    assert graph.num_nodes > 0


def test_in_distribution_split_missing_from_a_real_scene(tmp_path):
    scene = tmp_path / "chess"
    scene.mkdir()
    (scene / "TrainSplit.txt").write_text("sequence1\n")
    (scene / "TestSplit.txt").write_text("sequence2\n")
    with pytest.raises(FileNotFoundError, match="InDistributionSplit.txt"):
        SevenScenes(tmp_path, "chess", "in_distribution")


def test_format_version_is_in_the_fingerprint():
    fp = syn_build._fingerprint("tiny", 0, syn.PRESETS["tiny"])
    assert fp["format_version"] == syn.FORMAT_VERSION >= 2
    assert fp["config"]["in_distribution_sequences"] == 1
