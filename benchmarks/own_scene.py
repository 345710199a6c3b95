r"""A scene of one's own: models trained on a reconstruction's poses, measured against
the truth.

A user has images and the poses SfM gives them, not ground truth. This script
plays that on the rendered synthetic scene, whose true poses are known:

1. render the scene and keep the first ``--frames`` frames of ``--walks`` training
   walks, upscaled ``--upscale``× (SIFT needs the pixels);
2. reconstruct them with pycolmap from the images alone (SIFT, sequential or
   exhaustive matching, the renderer's camera given as a fixed PINHOLE camera), the
   largest model kept; ``--sfm truth`` instead writes the renderer's poses through
   a known similarity as the model (a stand-in that needs no SfM, for smoke runs);
3. ``org-pyg prepare colmap --test-every N``: every N-th registered frame is a test
   frame, the others train; the frames' detections are the renderer's (the noisy
   detections of the synthetic build; the detector is not what is measured here);
4. train each model on the SfM poses (``org-pyg train``, the demo's recipe) and
   evaluate it on the test frames (``org-pyg eval``): errors in the reconstruction's
   frame, in model units;
5. map the predictions into the renderer's frame with the similarity estimated from
   the registered *training* cameras (Umeyama, SfM centres → renderer centres;
   :func:`org_pyg.eval.align.align_poses`) and measure them against the renderer's
   poses, in metres and degrees; beside them the constant pose (the mean training
   pose) and the SfM poses of the test frames themselves (the floor: what the
   labels are worth).

Usage::

    python benchmarks/own_scene.py --write docs/benchmarks.md
    python benchmarks/own_scene.py --quick        # tiny scene, --sfm truth, 1 epoch
"""
from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path
from typing import Dict, List, Optional, Sequence

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import header, write_section  # noqa: E402  (benchmarks/common.py)

NAME = "own_scene"
SCENE = "walk"
MODELS = ("orgonly", "posenet")
CONSTANT = "constant pose (train mean)"
SFM = "SfM poses of the test frames"


# --------------------------------------------------------------------------- scene
def render_frames(out: Path, preset: str, seed: int, walks: int, frames: int,
                  upscale: int) -> Dict[str, object]:
    """Renders the scene and copies the chosen frames (upscaled) of its training walks
    into ``out/colmap/walk/images``; returns ``{"scene_dir", "truth" {name: [4, 4]
    camera-to-world}, "K" [3, 3] of the upscaled images, "detections" [(the frame's
    detection file, where it goes)]}`` (boxes are stored with their image's size, so
    they hold for the upscaled image)."""
    import cv2

    from org_pyg.data.datasets.synthetic import build_synthetic
    from org_pyg.data.detections import detection_path

    build = build_synthetic(preset, seed, root=out / "synth", train_sequences=walks,
                            test_sequences=1, in_distribution_sequences=0)
    meta = json.loads((build / "synthetic/synthetic.json").read_text())["intrinsics"]
    scene_dir = out / "colmap" / SCENE
    truth, detections = {}, []
    for w in range(1, walks + 1):
        for p in sorted((build / f"synthetic/seq-{w:02d}").glob("frame-*.color.png"))[:frames]:
            name = f"seq-{w:02d}/{p.name}"
            dst = scene_dir / "images" / name
            dst.parent.mkdir(parents=True, exist_ok=True)
            cv2.imwrite(str(dst), cv2.resize(cv2.imread(str(p)), None, fx=upscale, fy=upscale,
                                             interpolation=cv2.INTER_CUBIC))
            if detection_path(p).is_file():
                detections.append((detection_path(p), detection_path(dst)))
            truth[name] = np.loadtxt(str(p).replace(".color.png", ".pose.txt"))
    # pixel (i, j) covers [j, j+1) for the renderer and COLMAP alike: K scales by `upscale`
    K = upscale * np.array([[meta["fx"], 0, meta["cx"]], [0, meta["fy"], meta["cy"]],
                            [0, 0, 1 / upscale]])
    return {"scene_dir": scene_dir, "truth": truth, "K": K, "detections": detections}


def run_sfm(images: Path, work: Path, K: np.ndarray, matching: str = "sequential",
            threads: int = 2) -> Path:
    """pycolmap's pipeline on the images alone (the camera known and fixed): SIFT,
    ``matching`` (sequential or exhaustive), incremental mapping; returns the
    largest model's folder."""
    import pycolmap

    work.mkdir(parents=True, exist_ok=True)
    db = work / "database.db"
    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = "PINHOLE"
    reader.camera_params = ",".join(str(v) for v in (K[0, 0], K[1, 1], K[0, 2], K[1, 2]))
    extract = pycolmap.FeatureExtractionOptions()
    extract.num_threads = threads
    pycolmap.extract_features(db, images, camera_mode=pycolmap.CameraMode.SINGLE,
                              reader_options=reader, extraction_options=extract,
                              device=pycolmap.Device.cpu)
    match = pycolmap.FeatureMatchingOptions()
    match.num_threads = threads
    matcher = {"sequential": pycolmap.match_sequential,
               "exhaustive": pycolmap.match_exhaustive}[matching]
    matcher(db, matching_options=match, device=pycolmap.Device.cpu)
    opts = pycolmap.IncrementalPipelineOptions()
    opts.num_threads, opts.random_seed = threads, 0
    opts.ba_refine_focal_length = opts.ba_refine_extra_params = False
    opts.mapper.abs_pose_refine_focal_length = False
    (work / "sparse").mkdir(exist_ok=True)
    models = pycolmap.incremental_mapping(db, images, work / "sparse", options=opts)
    if not models:
        raise RuntimeError("pycolmap registered no image")
    best = max(models, key=lambda k: models[k].num_reg_images())
    return work / "sparse" / str(best)


#: The similarity of ``--sfm truth``: renderer frame → stand-in model frame.
STAND_IN = (0.37, np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]]),
            np.array([0.5, -2.0, 1.0]))


def write_stand_in(model_dir: Path, truth: Dict[str, np.ndarray], K: np.ndarray,
                   size) -> None:
    """A COLMAP model holding the renderer's poses mapped by :data:`STAND_IN`."""
    import pycolmap

    s, R, t = STAND_IN
    rec = pycolmap.Reconstruction()
    rec.add_camera_with_trivial_rig(pycolmap.Camera(
        model="PINHOLE", width=int(size[0]), height=int(size[1]),
        params=[K[0, 0], K[1, 1], K[0, 2], K[1, 2]], camera_id=1))
    for i, (name, T) in enumerate(sorted(truth.items()), 1):
        rot, centre = R @ T[:3, :3], s * R @ T[:3, 3] + t  # camera-to-world in the model
        rec.add_image_with_trivial_frame(
            pycolmap.Image(name=name, camera_id=1, image_id=i),
            pycolmap.Rigid3d(pycolmap.Rotation3d(rot.T), -rot.T @ centre))
    model_dir.mkdir(parents=True)
    rec.write_binary(str(model_dir))


# --------------------------------------------------------------------------- models
def train_overrides(model: str, *, root: Path, out: Path, epochs: int, image_size: int,
                    batch_size: int, seed: int) -> List[str]:
    """The ``--set`` overrides of one model on the COLMAP scene: the demo's widths and
    recipe (:mod:`org_pyg.experiments.demo`), resnet18 from random weights."""
    from org_pyg.experiments.demo import model_overrides, recipe_overrides

    sets = ["dataset.name=colmap", f"dataset.root={root}", f"dataset.scene={SCENE}",
            f"dataset.image_size={image_size}", "dataset.train_split=train",
            "dataset.val_split=test", "dataset.test_split=test", f"epochs={epochs}",
            f"batch_size={batch_size}", f"seed={seed}", f"optim.milestones=[{max(1, epochs // 2)}]",
            "optim.backbone_lr=1e-3", f"output={out}", "val_every=0", "progress=false",
            f"log_every={10 ** 6}", "eval.plot=false", "eval.dcre=false", "device=cpu",
            f"checkpoint_every={epochs}"]
    return sets + model_overrides(model, "resnet18", None) + recipe_overrides(model, epochs)


def aligned_errors(pred: np.ndarray, truth: np.ndarray, sim) -> Dict[str, np.ndarray]:
    """:func:`~org_pyg.eval.metrics.pose_errors` of SfM-frame poses ``[N, 4, 4]`` mapped
    by the similarity ``sim = (s, R, t)`` against the renderer's ``[N, 4, 4]``."""
    from org_pyg.eval.align import align_poses
    from org_pyg.eval.metrics import pose_errors

    return pose_errors(align_poses(pred, *sim), truth)


def predicted_poses(errors_json: Path) -> Dict[str, np.ndarray]:
    """Image name (relative to ``images/``) → predicted ``[4, 4]`` camera-to-world, from
    ``org-pyg eval``'s ``errors.json``."""
    from org_pyg.geometry import tq_to_matrix

    out = {}
    for f in json.loads(errors_json.read_text())["frames"]:
        name = "/".join(Path(f["image"]).parts[-2:])
        out[name] = np.asarray(tq_to_matrix(np.asarray(f["t_pred"]), np.asarray(f["q_pred"])))
    return out


def run(args) -> dict:
    """The whole study; returns the rows and the counts for the table."""
    from org_pyg.cli import main as cli_main
    from org_pyg.data.datasets.colmap import Colmap
    from org_pyg.eval.align import umeyama
    from org_pyg.eval.metrics import constant_pose_errors, mean_pose, summarize
    from org_pyg.geometry import tq_to_matrix

    out = Path(args.out)
    if out.exists():
        shutil.rmtree(out)
    t0 = time.perf_counter()
    scene = render_frames(out, args.preset, args.seed, args.walks, args.frames, args.upscale)
    scene_dir, truth, K = scene["scene_dir"], scene["truth"], scene["K"]
    t_render = time.perf_counter() - t0
    if args.sfm == "pycolmap":
        shutil.copytree(run_sfm(scene_dir / "images", out / "sfm", K, args.matching),
                        scene_dir / "sparse/0")
    else:
        import cv2
        first = cv2.imread(str(scene_dir / "images" / sorted(truth)[0]))
        write_stand_in(scene_dir / "sparse/0", truth, K, (first.shape[1], first.shape[0]))
    t_sfm = time.perf_counter() - t0 - t_render
    for src, dst in scene["detections"]:  # after SfM, which reads every file under images/
        dst.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(src, dst)
    root = scene_dir.parent
    if cli_main(["prepare", "colmap", "--root", str(root), "--scene", SCENE, "--test-every",
                 str(args.test_every), "--size", str(args.image_size), "--no-progress"]) != 0:
        raise RuntimeError("org-pyg prepare colmap failed")
    train, test = (Colmap(root, SCENE, s, image_size=None) for s in ("train", "test"))
    gt_train = np.stack([truth[n] for n in train.names])
    gt_test = np.stack([truth[n] for n in test.names])
    sim = umeyama(train.poses[:, :3, 3], gt_train[:, :3, 3])
    fit = aligned_errors(train.poses, gt_train, sim)["translation"]

    rows: Dict[str, dict] = {}
    t, q = mean_pose(train.poses)
    const = np.tile(np.asarray(tq_to_matrix(t, q)), (len(test), 1, 1))
    rows[CONSTANT] = {"sfm": summarize(constant_pose_errors(train.poses, test.poses)).to_dict(),
                      "aligned": summarize(aligned_errors(const, gt_test, sim)).to_dict(),
                      "seconds": 0.0}
    for model in args.models:
        run_dir = out / "runs" / model
        sets = train_overrides(model, root=root, out=run_dir, image_size=args.image_size,
                               epochs=args.epochs.get(model, 1), batch_size=args.batch_size,
                               seed=args.seed)
        t1 = time.perf_counter()
        code = cli_main(["train", *sum((["--set", s] for s in sets), [])])
        if code != 0:
            raise RuntimeError(f"org-pyg train {model} failed")
        seconds = time.perf_counter() - t1
        ev = run_dir / "eval-test"
        code = cli_main(["eval", "--config", str(run_dir / "config.yaml"), "--checkpoint",
                         str(run_dir), "--split", "test", "--out", str(ev), "--no-progress"])
        if code != 0:
            raise RuntimeError(f"org-pyg eval {model} failed")
        metrics = json.loads((ev / "metrics.json").read_text())
        pred = predicted_poses(ev / "errors.json")
        pred = np.stack([pred[n] for n in test.names])
        rows[model] = {"sfm": metrics["overall"], "units": metrics["units"],
                       "aligned": summarize(aligned_errors(pred, gt_test, sim)).to_dict(),
                       "seconds": seconds}
    rows[SFM] = {"sfm": None,
                 "aligned": summarize(aligned_errors(test.poses, gt_test, sim)).to_dict(),
                 "seconds": t_sfm}
    return {"rows": rows, "frames": len(truth), "registered": len(train) + len(test),
            "train": len(train), "test": len(test), "scale": sim[0],
            "fit_median": float(np.median(fit)), "fit_max": float(fit.max()),
            "render_s": t_render, "sfm_s": t_sfm, "wall_s": time.perf_counter() - t0}


# --------------------------------------------------------------------------- report
def format_table(res: dict) -> str:
    head = ("| row | SfM frame median t (model units) | SfM frame median r (°) | "
            "aligned median t (m) | aligned median r (°) | aligned mean t (m) | train (s) |\n"
            "|---|---:|---:|---:|---:|---:|---:|")
    lines = [head]
    for name, r in res["rows"].items():
        sfm = r["sfm"]
        a = r["aligned"]
        cells = (["–", "–"] if sfm is None else
                 [f"{sfm['median_translation']:.3f}", f"{sfm['median_rotation']:.1f}"])
        cells += [f"{a['median_translation']:.3f}", f"{a['median_rotation']:.1f}",
                  f"{a['mean_translation']:.3f}",
                  "–" if name in (CONSTANT, SFM) else f"{r['seconds']:.0f}"]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def check_lines(res: dict) -> List[str]:
    """Whether each model beats the constant pose, in both frames."""
    const = res["rows"][CONSTANT]
    out = []
    for name, r in res["rows"].items():
        if name in (CONSTANT, SFM):
            continue
        for frame in ("sfm", "aligned"):
            beat = all(r[frame][k] < const[frame][k]
                       for k in ("median_translation", "median_rotation"))
            out.append(f"- {name}, {'SfM frame' if frame == 'sfm' else 'aligned'}: both "
                       f"medians {'below' if beat else 'NOT below'} the constant pose's")
    return out


def render(res: dict, args, argv_text: str) -> str:
    epochs = ", ".join(f"{m} {args.epochs.get(m, 1)}" for m in args.models)
    sfm = (f"pycolmap {_pycolmap_version()} ({args.matching} matching, the renderer's camera "
           f"as a fixed PINHOLE camera, the largest model)" if args.sfm == "pycolmap" else
           "the renderer's poses through a known similarity (a stand-in, no SfM)")
    text = [header("A scene of one's own: trained on SfM poses", "own_scene.py", argv_text),
            "",
            f"Synthetic `{args.preset}` scene (seed {args.seed}), the first {args.frames} frames "
            f"of {args.walks} training walk(s) upscaled {args.upscale}× ({res['frames']} "
            f"frames), reconstructed by {sfm}: {res['registered']} of {res['frames']} "
            f"registered; `org-pyg prepare colmap --test-every {args.test_every}` gives "
            f"{res['train']} training and {res['test']} test frames. Models trained on the SfM "
            f"poses with the demo's recipe (resnet18 from random weights at a "
            f"{args.image_size} px short side; the renderer's noisy detections, people and "
            f"cars dropped; epochs {epochs}, batch {args.batch_size}), evaluated with `org-pyg eval` on the "
            f"test frames. *SfM frame*: errors against the SfM poses, in model units. "
            f"*Aligned*: the predictions mapped into the renderer's frame by the similarity "
            f"fitted to the {res['train']} training cameras (SfM centres → renderer centres, "
            f"Umeyama; scale {res['scale']:.3f} m per model unit, residual {res['fit_median']:.3f}"
            f" m median, {res['fit_max']:.3f} m max) against the renderer's poses, in metres. "
            f"The last row is the SfM poses of the test frames aligned the same way: the "
            f"labels' own error. Wall time {res['wall_s']:.0f} s (rendering "
            f"{res['render_s']:.0f} s, SfM {res['sfm_s']:.0f} s).",
            "", format_table(res), "", "Checks:", "", *check_lines(res)]
    return "\n".join(text).replace(" (also `make bench`)", "")


def _pycolmap_version() -> str:
    try:
        import pycolmap
        return pycolmap.__version__
    except Exception:  # noqa: BLE001
        return "?"


def main(argv: Optional[Sequence[str]] = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--preset", default="small", choices=("tiny", "small", "full"))
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--walks", type=int, default=1, help="training walks reconstructed")
    p.add_argument("--frames", type=int, default=80, help="frames of each walk")
    p.add_argument("--upscale", type=int, default=2)
    p.add_argument("--sfm", default="pycolmap", choices=("pycolmap", "truth"))
    p.add_argument("--matching", default="sequential", choices=("sequential", "exhaustive"))
    p.add_argument("--test-every", type=int, default=4)
    p.add_argument("--models", default=",".join(MODELS))
    p.add_argument("--epochs", default="orgonly=300,posenet=100",
                   help="per model (default: orgonly=300,posenet=100; a third of that "
                        "leaves the rotations undertrained)")
    p.add_argument("--image-size", type=int, default=64)
    p.add_argument("--batch-size", type=int, default=8)
    p.add_argument("--out", default="runs/bench/own_scene")
    p.add_argument("--quick", action="store_true",
                   help="smoke run: tiny preset, --sfm truth, 1 epoch, 32 px")
    p.add_argument("--write", default=None, metavar="FILE",
                   help="replace this benchmark's section of FILE (e.g. docs/benchmarks.md)")
    args = p.parse_args(argv)
    if args.quick:
        args.preset, args.sfm, args.image_size, args.batch_size = "tiny", "truth", 32, 4
        args.epochs = "orgonly=1,posenet=1"
    args.models = [m for m in args.models.split(",") if m]
    args.epochs = {k: int(v) for k, v in (e.split("=") for e in args.epochs.split(",") if e)}
    argv_text = " ".join(argv if argv is not None else sys.argv[1:])
    res = run(args)
    text = render(res, args, argv_text)
    print(text)
    if args.write:
        write_section(Path(args.write), text, NAME)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
