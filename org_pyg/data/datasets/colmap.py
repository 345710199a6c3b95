r"""A scene of one's own, from a COLMAP reconstruction.

Layout (a COLMAP project, with two split files added)::

    <root>/<scene>/images/<name>          the images COLMAP was run on (subfolders allowed)
    <root>/<scene>/sparse/0/cameras.bin   or .txt; images.bin / .txt; points3D.bin / .txt
    <root>/<scene>/train.txt              image names, one a line, as COLMAP stores them
    <root>/<scene>/test.txt               (relative to images/, "/" separated)
    <root>/<scene>/scale.txt              optional: metres per model unit, one number

Conventions:

* COLMAP stores each image's world-to-camera pose ``(qvec, tvec)``, ``X_c = R X_w +
  t``, with ``qvec = [w, x, y, z]`` of ``R``. :attr:`Colmap.poses` are
  camera-to-world like every other dataset's: ``[Rᵀ | -Rᵀ t]``, so the translation is
  the camera centre.
* The world frame is the reconstruction's own: its origin, axes and "up" are
  arbitrary (gravity is not known) and so is its scale. ``scale`` (metres per model
  unit, from the ``scale`` argument or ``scale.txt``) multiplies the camera centres;
  without one they stay in model units, and :attr:`Colmap.units` says which.
* Intrinsics come from each image's camera: focal length and principal point of
  PINHOLE, SIMPLE_PINHOLE, SIMPLE_RADIAL, RADIAL and OPENCV cameras. Distortion
  parameters are ignored (the images are read as stored); undistort the project
  first (``colmap image_undistorter``, which writes PINHOLE cameras) where the lens
  distorts noticeably.

Models are read with ``pycolmap`` (the ``colmap`` extra) when it is installed;
without it a text model is read by :func:`read_text_model` and a binary one is an
error naming the extra.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar, Dict, List, Optional, Sequence, Tuple, Union

import numpy as np

from ... import _optional
from ..._errors import DataFileError
from .._files import read_text
from ..stats import PIXEL_STATS_FILE, POSE_STATS_FILE, PoseStats, compute_pose_stats
from .common import FrameIndex, PathLike, RelocDataset

#: Camera models whose focal length and principal point are read: name → indices of
#: ``(fx, fy, cx, cy)`` in COLMAP's parameter list (one focal for the SIMPLE_ ones).
CAMERA_MODELS: Dict[str, Tuple[int, int, int, int]] = {
    "SIMPLE_PINHOLE": (0, 0, 1, 2), "PINHOLE": (0, 1, 2, 3), "SIMPLE_RADIAL": (0, 0, 1, 2),
    "RADIAL": (0, 0, 1, 2), "OPENCV": (0, 1, 2, 3)}
#: Number of parameters of each model, for the text reader's checks.
CAMERA_PARAMS = {"SIMPLE_PINHOLE": 3, "PINHOLE": 4, "SIMPLE_RADIAL": 4, "RADIAL": 5,
                 "OPENCV": 8}
SPLIT_FILES = {"train": "train.txt", "test": "test.txt"}
SCALE_FILE = "scale.txt"
MODEL_DIR = "sparse/0"
IMAGES_DIR = "images"


@dataclass(frozen=True)
class ColmapCamera:
    """One COLMAP camera: ``model`` name, image ``width`` / ``height`` in pixels and
    its parameter list as COLMAP stores it."""
    camera_id: int
    model: str
    width: int
    height: int
    params: Tuple[float, ...]


@dataclass(frozen=True)
class ColmapImage:
    """One registered image: its ``name`` (relative to ``images/``), world-to-camera
    rotation quaternion ``qvec`` ``[w, x, y, z]`` and translation ``tvec`` (model
    units), and its camera."""
    image_id: int
    name: str
    qvec: Tuple[float, float, float, float]
    tvec: Tuple[float, float, float]
    camera: ColmapCamera


def camera_to_world(qvec: Sequence[float], tvec: Sequence[float]) -> np.ndarray:
    """The float64 ``[4, 4]`` camera-to-world pose of COLMAP's world-to-camera
    ``(qvec [w, x, y, z], tvec [3])``: ``[Rᵀ | -Rᵀ t]`` (translation = camera
    centre, in the model's units)."""
    w, x, y, z = np.asarray(qvec, dtype=np.float64) / np.linalg.norm(qvec)
    rot = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                    [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                    [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
    pose = np.eye(4)
    pose[:3, :3] = rot.T
    pose[:3, 3] = -rot.T @ np.asarray(tvec, dtype=np.float64)
    return pose


def intrinsics_matrix(camera: ColmapCamera) -> np.ndarray:
    """``[3, 3]`` camera matrix in pixels of ``camera`` (distortion ignored).

    Raises:
        DataFileError: for a camera model other than those of :data:`CAMERA_MODELS`.
    """
    if camera.model not in CAMERA_MODELS:
        raise DataFileError(f"camera {camera.camera_id} is a {camera.model} camera; handled: "
                            f"{', '.join(CAMERA_MODELS)}")
    fx, fy, cx, cy = (camera.params[i] for i in CAMERA_MODELS[camera.model])
    return np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]], dtype=np.float64)


# --------------------------------------------------------------------------- readers
def model_files(folder: PathLike) -> Tuple[str, Path, Path]:
    """``(format, cameras file, images file)`` of the COLMAP model in ``folder``:
    ``"bin"`` when ``cameras.bin`` and ``images.bin`` are there, else ``"txt"``.

    Raises:
        FileNotFoundError: naming the folder, when neither pair is there.
    """
    folder = Path(folder)
    for ext in ("bin", "txt"):
        cams, ims = folder / f"cameras.{ext}", folder / f"images.{ext}"
        if cams.is_file() and ims.is_file():
            return ext, cams, ims
    raise FileNotFoundError(f"COLMAP model not found: {folder} (expected cameras.bin, "
                            f"images.bin, points3D.bin or the .txt files, as COLMAP's mapper "
                            f"writes them into sparse/0)")


def read_model(folder: PathLike) -> Dict[str, ColmapImage]:
    """The registered images of the COLMAP model in ``folder`` (binary or text),
    keyed by name, read with ``pycolmap``; without it a text model is read by
    :func:`read_text_model`.

    Raises:
        FileNotFoundError: no model in ``folder``.
        ImportError: a binary model and no ``pycolmap`` (names the ``colmap`` extra).
        DataFileError: naming the folder, when pycolmap cannot read it.
    """
    fmt, _, _ = model_files(folder)
    pycolmap = _optional.pycolmap()
    if pycolmap is None:
        if fmt == "txt":
            return read_text_model(folder)
        raise ImportError(f"{folder}: a binary COLMAP model is read with pycolmap, and "
                          f"{_optional.PYCOLMAP_MISSING}; or convert the model to text with "
                          f"`colmap model_converter --output_type TXT`")
    rec = pycolmap.Reconstruction()
    try:
        rec.read(str(folder))
    except Exception as e:  # pycolmap raises RuntimeError / ValueError of its own
        raise DataFileError(f"{folder}: pycolmap could not read the COLMAP model "
                            f"({' '.join(str(e).split())})") from None
    cameras = {cid: ColmapCamera(int(cid), _model_name(c.model), int(c.width), int(c.height),
                                 tuple(float(v) for v in c.params))
               for cid, c in rec.cameras.items()}
    out = {}
    for iid, im in rec.images.items():
        if not getattr(im, "has_pose", getattr(im, "registered", True)):
            continue
        cfw = im.cam_from_world
        cfw = cfw() if callable(cfw) else cfw  # a method since pycolmap 3.12
        x, y, z, w = (float(v) for v in cfw.rotation.quat)  # Eigen's [x, y, z, w]
        out[im.name] = ColmapImage(int(iid), im.name, (w, x, y, z),
                                   tuple(float(v) for v in cfw.translation),
                                   cameras[im.camera_id])
    return out


def _model_name(model) -> str:
    return getattr(model, "name", None) or str(model).split(".")[-1]


def read_text_model(folder: PathLike) -> Dict[str, ColmapImage]:
    """The images of a COLMAP text model (``cameras.txt``, ``images.txt`` in
    ``folder``), keyed by name, without pycolmap. ``images.txt`` holds two lines per
    image, ``IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME`` and its 2-D points (which
    are skipped); ``#`` lines are comments.

    Raises:
        FileNotFoundError: a file is missing.
        DataFileError: naming the file and line, for a line that is not of that form,
            a camera of an unknown model or parameter count, an image whose camera
            is not listed.
    """
    folder = Path(folder)
    cams_path, ims_path = folder / "cameras.txt", folder / "images.txt"
    for p in (cams_path, ims_path):
        if not p.is_file():
            raise FileNotFoundError(f"COLMAP text model file not found: {p}")
    cameras: Dict[int, ColmapCamera] = {}
    for lineno, line in _lines(cams_path, "COLMAP cameras (CAMERA_ID MODEL WIDTH HEIGHT "
                                          "PARAMS[])"):
        f = line.split()
        try:
            cam = ColmapCamera(int(f[0]), f[1], int(f[2]), int(f[3]),
                               tuple(float(v) for v in f[4:]))
        except (ValueError, IndexError):
            raise DataFileError(f"{cams_path}, line {lineno}: expected 'CAMERA_ID MODEL WIDTH "
                                f"HEIGHT PARAMS[]', got {line!r}") from None
        want = CAMERA_PARAMS.get(cam.model)
        if want is not None and len(cam.params) != want:
            raise DataFileError(f"{cams_path}, line {lineno}: a {cam.model} camera has {want} "
                                f"parameters, got {len(cam.params)}")
        cameras[cam.camera_id] = cam
    out: Dict[str, ColmapImage] = {}
    lines = _lines(ims_path, "COLMAP images (two lines per image)", keep_blank=True)
    i = 0
    while i < len(lines):
        lineno, line = lines[i]
        if not line.strip():  # a blank line where an image line would start
            i += 1
            continue
        f = line.split(maxsplit=9)
        try:
            iid, cid = int(f[0]), int(f[8])
            q = tuple(float(v) for v in f[1:5])
            t = tuple(float(v) for v in f[5:8])
            name = f[9].strip()
        except (ValueError, IndexError):
            raise DataFileError(f"{ims_path}, line {lineno}: expected 'IMAGE_ID QW QX QY QZ TX "
                                f"TY TZ CAMERA_ID NAME', got {line[:80]!r}") from None
        if cid not in cameras:
            raise DataFileError(f"{ims_path}, line {lineno}: image {name!r} has camera {cid}, "
                                f"which {cams_path} does not list")
        out[name] = ColmapImage(iid, name, q, t, cameras[cid])
        i += 2  # the image's line of 2-D points follows (possibly blank)
    return out


def _lines(path: Path, what: str, keep_blank: bool = False) -> List[Tuple[int, str]]:
    text = read_text(path, what)
    return [(n, ln) for n, ln in enumerate(text.splitlines(), 1)
            if not ln.lstrip().startswith("#") and (keep_blank or ln.strip())]


def read_split(path: Path) -> List[Tuple[int, str]]:
    """``(line number, image name)`` of each non-empty line of a split file (``#``
    starts a comment).

    Raises:
        FileNotFoundError: no such file.
        DataFileError: naming the file and line, for a name listed twice.
    """
    if not path.is_file():
        raise FileNotFoundError(f"COLMAP split file not found: {path} (expected image names, "
                                f"one a line, relative to images/; `org-pyg prepare colmap` "
                                f"writes train.txt and test.txt)")
    out, seen = [], {}
    for lineno, line in enumerate(read_text(path, "image names, one a line").splitlines(), 1):
        name = line.split("#", 1)[0].strip()
        if not name:
            continue
        if name in seen:
            raise DataFileError(f"{path}, line {lineno}: image {name!r} is listed twice (first "
                                f"on line {seen[name]})")
        seen[name] = lineno
        out.append((lineno, name))
    return out


def read_scale(path: Path) -> float:
    """Metres per model unit from a ``scale.txt``: one positive number (``#``
    comments ignored).

    Raises:
        DataFileError: naming the file, for anything else.
    """
    text = read_text(path, "one number, metres per model unit")
    tokens = " ".join(ln.split("#", 1)[0] for ln in text.splitlines()).split()
    try:
        if len(tokens) != 1:
            raise ValueError
        return _check_scale(float(tokens[0]))
    except ValueError:
        raise DataFileError(f"{path}: expected one positive number (metres per model unit), "
                            f"got {tokens[:3]!r}") from None


def _check_scale(scale: float) -> float:
    scale = float(scale)
    if not (np.isfinite(scale) and scale > 0):
        raise ValueError(f"scale must be a positive number of metres per model unit, "
                         f"got {scale!r}")
    return scale


# --------------------------------------------------------------------------- dataset
class Colmap(RelocDataset):
    r"""A scene reconstructed by COLMAP, train or test split (see the module doc for
    the layout and the conventions).

    Args:
        root (str or Path): folder holding the scene folders.
        scene (str): the scene folder (a COLMAP project).
        split (str): ``"train"`` (``train.txt``) or ``"test"`` (``test.txt``).
        scale (float, optional): metres per model unit; the camera centres are
            multiplied by it. ``None`` reads ``<scene>/scale.txt`` when there is one,
            else keeps model units. (default: ``None``)
        model (str): the model folder inside the scene. (default: ``"sparse/0"``)
        **kwargs: see :class:`~org_pyg.data.datasets.common.RelocDataset`.

    Frames are in the split file's order; a frame's sequence is the folder of its
    image name (the scene's name for an image directly in ``images/``). Without a
    ``pose_stats.txt`` poses are normalised by the training split's mean / std, as
    a reconstruction's origin is arbitrary.

    Attributes (besides the base's):
        poses: float64 ``[N, 4, 4]`` camera-to-world, in :attr:`units`.
        names (list of str): the COLMAP image names.
        scale (float): metres per model unit (1.0 when none was given).
        units (str): ``"metres"`` when a scale was given, else ``"model units"``.
        cameras (list of ColmapCamera): each frame's camera.
    """

    name: ClassVar[str] = "COLMAP"
    splits: ClassVar[Tuple[str, ...]] = tuple(SPLIT_FILES)
    image_description: ClassVar[str] = "an image of the COLMAP project's images/ folder"

    def __init__(self, root: PathLike, scene: str, split: str = "train", *,
                 scale: Optional[float] = None, model: str = MODEL_DIR, **kwargs):
        self._scale_arg = None if scale is None else _check_scale(scale)
        self.model_dir = Path(root) / str(scene) / model
        super().__init__(root, scene, split, **kwargs)

    def _root_contents(self) -> str:
        return "the scene folders (COLMAP projects with images/ and sparse/0/)"

    @property
    def scene_dir(self) -> Path:
        return self.root / self.scene

    def _resolve_scale(self) -> Tuple[float, str]:
        if self._scale_arg is not None:
            return self._scale_arg, "metres"
        path = self.scene_dir / SCALE_FILE
        if path.is_file():
            return read_scale(path), "metres"
        return 1.0, "model units"

    def _index(self) -> FrameIndex:
        if not self.scene_dir.is_dir():
            raise FileNotFoundError(f"COLMAP scene folder not found: {self.scene_dir} "
                                    f"(expected a COLMAP project: images/, {MODEL_DIR}/, "
                                    f"train.txt, test.txt)")
        self.scale, self.units = self._resolve_scale()
        self.names, poses, cams = self._read_split(self.split)
        self.cameras: List[ColmapCamera] = cams
        images = [self.scene_dir / IMAGES_DIR / n for n in self.names]
        split_file = self.scene_dir / SPLIT_FILES[self.split]
        for name, path in zip(self.names, images):
            if not path.is_file():
                raise FileNotFoundError(f"COLMAP image not found: {path} (image {name!r} of "
                                        f"{split_file}, registered in {self.model_dir})")
        seqs = [n.rsplit("/", 1)[0] if "/" in n else self.scene for n in self.names]
        return FrameIndex([str(p) for p in images], poses.reshape(-1, 4, 4), seqs)

    def _read_split(self, split: str) -> Tuple[List[str], np.ndarray, List[ColmapCamera]]:
        """Names, camera-to-world poses (scaled) and cameras of a split's images."""
        split_file = self.scene_dir / SPLIT_FILES[split]
        listed = read_split(split_file)
        model = self.model()
        names, poses, cams = [], [], []
        for lineno, name in listed:
            im = model.get(name)
            if im is None:
                raise DataFileError(f"{split_file}, line {lineno}: image {name!r} is not "
                                    f"registered in the COLMAP model {self.model_dir} (no pose; "
                                    f"leave it out of the split)")
            if im.camera.model not in CAMERA_MODELS:
                raise DataFileError(f"{self.model_dir}: image {name!r} has camera "
                                    f"{im.camera.camera_id} of model {im.camera.model}, which "
                                    f"is not handled (handled: {', '.join(CAMERA_MODELS)}; "
                                    f"`colmap image_undistorter` writes PINHOLE cameras)")
            pose = camera_to_world(im.qvec, im.tvec)
            pose[:3, 3] *= self.scale
            names.append(name)
            poses.append(pose)
            cams.append(im.camera)
        return names, np.array(poses, dtype=np.float64).reshape(-1, 4, 4), cams

    def model(self) -> Dict[str, ColmapImage]:
        """The registered images of the scene's COLMAP model, by name (read once).

        Raises:
            DataFileError: naming the model folder, when it registers no image.
        """
        if "_model" not in self.__dict__:
            model = read_model(self.model_dir)
            if not model:
                raise DataFileError(f"{self.model_dir}: the COLMAP model registers no image "
                                    f"(an empty reconstruction; rerun the mapper)")
            self._model = model
        return self._model

    def intrinsics(self, index: int = 0) -> np.ndarray:
        """``[3, 3]`` camera matrix of frame ``index`` in pixels of its stored image,
        from its COLMAP camera (focal length and principal point; distortion
        ignored)."""
        return intrinsics_matrix(self.cameras[index])

    def default_pose_stats(self) -> PoseStats:
        """Mean / std of the training split's camera centres (a reconstruction's
        origin and scale are arbitrary)."""
        poses = self.poses if self.split == self.splits[0] else self._read_split(self.splits[0])[1]
        return compute_pose_stats(poses)


def units_of(root: PathLike, scene: str, scale: Optional[float] = None) -> str:
    """``"metres"`` when a COLMAP scene has a scale (the ``scale`` argument or its
    ``scale.txt``), else ``"model units"``, without reading the model."""
    if scale is not None or (Path(root) / str(scene) / SCALE_FILE).is_file():
        return "metres"
    return "model units"


# --------------------------------------------------------------------------- preparing
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


def prepare_colmap(root: PathLike, scene: str, *, test_every: Optional[int] = None,
                   test_prefix: Optional[str] = None, scale: Optional[float] = None,
                   model: str = MODEL_DIR, image_size: Optional[int] = 256,
                   overwrite: bool = False, progress: bool = False) -> Dict[str, object]:
    """Checks a COLMAP project, writes its split files by a rule, and its pose and
    pixel statistics from the training split.

    The registered images, in name order, go to ``test.txt`` when they are every
    ``test_every``-th one (the ``test_every``-th, ``2 * test_every``-th, ...) or when
    their name starts with ``test_prefix`` (exactly one of the two), and to
    ``train.txt`` otherwise. ``scale`` (metres per model unit) is written to
    ``scale.txt``. Existing files are an error unless ``overwrite``.

    Returns:
        ``{"registered", "train", "test"}`` counts, ``"unregistered"`` (the names of
        the images under ``images/`` that the model gives no pose), ``"units"`` and
        ``"written"`` (the paths written).

    Raises:
        FileNotFoundError / DataFileError: as :class:`Colmap`, for the scene, its
        model, an unhandled camera model, a registered image without its file.
        ValueError: a bad rule, or one that leaves a split empty.
    """
    if (test_every is None) == (test_prefix is None):
        raise ValueError("prepare colmap: give one rule, test_every (--test-every N) or "
                         "test_prefix (--test-prefix PREFIX)")
    if test_every is not None and int(test_every) < 2:
        raise ValueError(f"prepare colmap: test_every must be >= 2, got {test_every}")
    scene_dir = Path(root) / str(scene)
    if not scene_dir.is_dir():
        raise FileNotFoundError(f"COLMAP scene folder not found: {scene_dir}")
    images_dir = scene_dir / IMAGES_DIR
    if not images_dir.is_dir():
        raise FileNotFoundError(f"COLMAP images folder not found: {images_dir} (the images "
                                f"the model was reconstructed from)")
    model_dir = scene_dir / model
    registered = read_model(model_dir)
    if not registered:
        raise DataFileError(f"{model_dir}: the COLMAP model registers no image (an empty "
                            f"reconstruction; rerun the mapper)")
    for name, im in registered.items():
        if im.camera.model not in CAMERA_MODELS:
            raise DataFileError(f"{model_dir}: image {name!r} has camera {im.camera.camera_id} "
                                f"of model {im.camera.model}, which is not handled (handled: "
                                f"{', '.join(CAMERA_MODELS)})")
        if not (images_dir / name).is_file():
            raise FileNotFoundError(f"COLMAP image not found: {images_dir / name} (image "
                                    f"{name!r}, registered in {model_dir})")
    on_disk = sorted(p.relative_to(images_dir).as_posix() for p in images_dir.rglob("*")
                     if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file())
    names = sorted(registered)
    if test_every is not None:
        test = {n for i, n in enumerate(names, 1) if i % int(test_every) == 0}
    else:
        test = {n for n in names if n.startswith(test_prefix)}
    splits = {"train": [n for n in names if n not in test], "test": [n for n in names if n in test]}
    for split, listed in splits.items():
        if not listed:
            raise ValueError(f"prepare colmap: the rule leaves the {split} split empty "
                             f"({len(names)} registered images)")
    files = {s: scene_dir / f for s, f in SPLIT_FILES.items()}
    if scale is not None:
        files["scale"] = scene_dir / SCALE_FILE
    if not overwrite:  # the stats files too, before anything is written
        for path in (*files.values(), scene_dir / POSE_STATS_FILE, scene_dir / PIXEL_STATS_FILE):
            if path.exists():
                raise FileExistsError(f"{path} already exists; refusing to overwrite it (pass "
                                      f"--overwrite)")
    from ..._io import atomic_write

    written = {}
    for split, listed in splits.items():
        written[split] = atomic_write(files[split], "\n".join(listed) + "\n")
    if scale is not None:
        written["scale"] = atomic_write(files["scale"], f"{_check_scale(scale):.17g}\n")
    written.update(Colmap.write_stats(root, scene, overwrite=overwrite, image_size=image_size,
                                      progress=progress, model=model))
    return {"registered": len(names), "train": len(splits["train"]),
            "test": len(splits["test"]), "unregistered": [n for n in on_disk if n not in registered],
            "units": units_of(root, scene), "written": written}


__all__ = ["Colmap", "ColmapCamera", "ColmapImage", "CAMERA_MODELS", "camera_to_world",
           "intrinsics_matrix", "read_model", "read_text_model", "read_split", "read_scale",
           "model_files", "units_of", "prepare_colmap", "SPLIT_FILES", "SCALE_FILE", "MODEL_DIR",
           "IMAGES_DIR"]
