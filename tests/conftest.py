import os

import pytest
import torch


def _devices():
    devices = [pytest.param("cpu", id="cpu")]
    reason = "no CUDA device on this machine" if not torch.cuda.is_available() else ""
    devices.append(pytest.param("cuda", id="cuda", marks=[
        pytest.mark.cuda, pytest.mark.skipif(not torch.cuda.is_available(), reason=reason)]))
    return devices


@pytest.fixture(params=_devices())
def device(request):
    """Runs a test on the CPU and, when one is present, on a CUDA device."""
    return torch.device(request.param)


if os.environ.get("PYTEST_XDIST_WORKER"):
    # pytest -n: the workers share the cores, so each computes on one thread (the
    # tests that set a count restore the one they found)
    torch.set_num_threads(1)


@pytest.fixture(autouse=True, scope="session")
def _private_scene_cache(tmp_path_factory):
    """No test reads or writes the user's cache of synthetic scenes."""
    before = os.environ.get("ORG_PYG_CACHE")
    os.environ["ORG_PYG_CACHE"] = str(tmp_path_factory.mktemp("org_pyg_cache"))
    yield
    if before is None:
        os.environ.pop("ORG_PYG_CACHE", None)
    else:
        os.environ["ORG_PYG_CACHE"] = before


@pytest.fixture(scope="session")
def sfm_walk(tmp_path_factory):
    """The first 40 frames of one walk of the `small` synthetic scene, upscaled 2x (at
    160x120 SIFT finds too little), and the model pycolmap reconstructs from the images
    alone, made once for the tests that need a real reconstruction:
    ``{"build", "images" (holding seq-01/...), "K", "model", "truth" (image name →
    4x4 renderer pose), "up"}``. Tests copy what they change."""
    import json
    import shutil

    import cv2
    import numpy as np

    from org_pyg.data.datasets.synthetic import build_synthetic
    from tests.data.test_colmap import run_sfm

    tmp = tmp_path_factory.mktemp("sfm_walk")
    build = build_synthetic("small", root=tmp / "synth", train_sequences=1,
                            test_sequences=1, in_distribution_sequences=0)
    meta = json.loads((build / "synthetic/synthetic.json").read_text())["intrinsics"]
    up, images, truth = 2, tmp / "images", {}
    for p in sorted((build / "synthetic/seq-01").glob("frame-*.color.png"))[:40]:
        name = f"seq-01/{p.name}"
        (images / "seq-01").mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(images / name), cv2.resize(cv2.imread(str(p)), None, fx=up, fy=up,
                                                   interpolation=cv2.INTER_CUBIC))
        truth[name] = np.loadtxt(str(p).replace(".color.png", ".pose.txt"))
    # the renderer's pixel (i, j) covers [j, j+1) as COLMAP's does: K scales by `up`
    K = up * np.array([[meta["fx"], 0, meta["cx"]], [0, meta["fy"], meta["cy"]], [0, 0, 1 / up]])
    model = run_sfm(images, tmp / "sfm", K)
    yield {"build": build, "images": images, "K": K, "model": model, "truth": truth, "up": up}
    shutil.rmtree(tmp, ignore_errors=True)
