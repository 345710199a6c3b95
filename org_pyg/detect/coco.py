r"""Boxes in the COCO JSON format: reading and checking a file (:func:`read_coco`),
writing one (:func:`coco_dict`), and detection quality measured by ``pycocotools``
(:func:`coco_evaluate`, :func:`evaluate_detector`) with its errors by kind
(:func:`detection_errors`).

A COCO file holds ``images`` (``id``, ``file_name`` relative to an image folder,
``width``, ``height``), ``annotations`` (``image_id``, ``category_id``, ``bbox``
``[x, y, w, h]`` in pixels, optional ``iscrowd``) and ``categories`` (``id``,
``name``). The detector's class ``i`` is the ``i``-th category in ascending id.
Every problem is one :class:`~org_pyg._errors.DataFileError` naming the file and
the field (``annotations[3].bbox``).
"""
from __future__ import annotations

import contextlib
import io
import json
import os
import pathlib
from dataclasses import dataclass
from typing import Any, Dict, List, Mapping, Sequence, Union

import numpy as np

from .._errors import DataFileError

PathLike = Union[str, os.PathLike]

#: How far (pixels) a box may reach past the image border before it is an error;
#: a box within it is clipped (float rounding of exported boxes).
BORDER_TOLERANCE = 1.0


@dataclass
class CocoImage:
    """One image of a COCO file.

    Attributes:
        id: the COCO image id.
        path: the image file (``images_root / file_name``).
        width, height: its size in pixels, as the file states.
        boxes: float32 ``[n, 4]`` ``x1, y1, x2, y2`` pixels (crowd boxes left out).
        labels: int64 ``[n]`` class index (position of the category in
            :attr:`CocoBoxes.class_names`).
    """

    id: int
    path: pathlib.Path
    width: int
    height: int
    boxes: np.ndarray
    labels: np.ndarray


@dataclass
class CocoBoxes:
    """A checked COCO file: its images with their boxes, and the classes.

    Attributes:
        path: the JSON file.
        images_root: the folder ``file_name`` is relative to.
        class_names: category names in ascending category id (class index ``i``).
        category_ids: the COCO id of each class index.
        images: the :class:`CocoImage` list, in file order.
        data: the parsed JSON (what ``pycocotools`` is given).
    """

    path: pathlib.Path
    images_root: pathlib.Path
    class_names: List[str]
    category_ids: List[int]
    images: List[CocoImage]
    data: Dict[str, Any]

    def __len__(self) -> int:
        return len(self.images)


def _fail(path, field: str, problem: str) -> DataFileError:
    return DataFileError(f"{path}: {field}: {problem}")


def _list(data: Mapping, key: str, path) -> list:
    if key not in data:
        raise _fail(path, key, "missing (a COCO file has 'images', 'annotations' and "
                               "'categories')")
    if not isinstance(data[key], list):
        raise _fail(path, key, f"expected a list, got {type(data[key]).__name__}")
    return data[key]


def _field(entry: Any, key: str, kind, where: str, path):
    if not isinstance(entry, dict):
        raise _fail(path, where, f"expected an object, got {type(entry).__name__}")
    if key not in entry:
        raise _fail(path, f"{where}.{key}", "missing")
    value = entry[key]
    kinds = kind if isinstance(kind, tuple) else (kind,)
    if isinstance(value, bool) or not isinstance(value, kinds):
        names = " or ".join(k.__name__ for k in kinds)
        raise _fail(path, f"{where}.{key}", f"expected {names}, got {value!r}")
    return value


def read_coco(annotations: PathLike, images_root: PathLike,
              check_files: bool = True) -> CocoBoxes:
    """Reads and checks a COCO JSON file over the image folder ``images_root``.

    Args:
        annotations: the JSON file.
        images_root: the folder the images' ``file_name`` is relative to.
        check_files: every image file must exist.

    Raises:
        DataFileError: naming the file and the field: a missing key, a value of the
            wrong type, a duplicate id, an annotation of an unknown image or
            category, a box outside its image or without area, an image file that
            does not exist.
    """
    path = pathlib.Path(annotations)
    root = pathlib.Path(images_root)
    if not path.is_file():
        raise DataFileError(f"{path}: no COCO annotation file")
    if check_files and not root.is_dir():
        raise DataFileError(f"{root}: no image folder (given with the COCO file {path})")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, ValueError) as e:
        raise DataFileError(f"{path}: not a JSON file ({e})") from None
    if not isinstance(data, dict):
        raise DataFileError(f"{path}: expected a JSON object with 'images', 'annotations' "
                            f"and 'categories', got {type(data).__name__}")
    images, anns, cats = (_list(data, k, path) for k in ("images", "annotations",
                                                         "categories"))
    if not cats:
        raise _fail(path, "categories", "empty (at least one category is needed)")
    by_cat: Dict[int, str] = {}
    for i, c in enumerate(cats):
        cid = _field(c, "id", int, f"categories[{i}]", path)
        name = _field(c, "name", str, f"categories[{i}]", path)
        if cid in by_cat:
            raise _fail(path, f"categories[{i}].id", f"duplicate id {cid}")
        by_cat[cid] = name
    category_ids = sorted(by_cat)
    label_of = {cid: k for k, cid in enumerate(category_ids)}
    entries: Dict[int, dict] = {}
    order: List[int] = []
    for i, im in enumerate(images):
        where = f"images[{i}]"
        iid = _field(im, "id", int, where, path)
        name = _field(im, "file_name", str, where, path)
        w = _field(im, "width", int, where, path)
        h = _field(im, "height", int, where, path)
        if w <= 0 or h <= 0:
            raise _fail(path, f"{where}.width/height", f"expected positive sizes, got {w}x{h}")
        if iid in entries:
            raise _fail(path, f"{where}.id", f"duplicate id {iid}")
        file = root / name
        if check_files and not file.is_file():
            raise _fail(path, f"{where}.file_name", f"image file {file} does not exist")
        entries[iid] = {"path": file, "width": w, "height": h, "boxes": [], "labels": []}
        order.append(iid)
    for i, a in enumerate(anns):
        where = f"annotations[{i}]"
        iid = _field(a, "image_id", int, where, path)
        cid = _field(a, "category_id", int, where, path)
        bbox = _field(a, "bbox", list, where, path)
        if iid not in entries:
            raise _fail(path, f"{where}.image_id", f"unknown image id {iid}")
        if cid not in by_cat:
            raise _fail(path, f"{where}.category_id", f"unknown category id {cid} (the "
                                                      f"categories have {category_ids})")
        if len(bbox) != 4 or not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                     for v in bbox):
            raise _fail(path, f"{where}.bbox", f"expected [x, y, w, h] numbers, got {bbox!r}")
        x, y, w, h = (float(v) for v in bbox)
        e = entries[iid]
        if not (w > 0 and h > 0):
            raise _fail(path, f"{where}.bbox", f"{bbox!r} has no area")
        t = BORDER_TOLERANCE
        if x < -t or y < -t or x + w > e["width"] + t or y + h > e["height"] + t:
            raise _fail(path, f"{where}.bbox", f"{bbox!r} lies outside image {iid} "
                                               f"({e['width']}x{e['height']})")
        if a.get("iscrowd", 0):
            continue
        x1, y1 = max(x, 0.0), max(y, 0.0)
        x2, y2 = min(x + w, float(e["width"])), min(y + h, float(e["height"]))
        e["boxes"].append([x1, y1, x2, y2])
        e["labels"].append(label_of[cid])
    out = [CocoImage(iid, e["path"], e["width"], e["height"],
                     np.asarray(e["boxes"], np.float32).reshape(-1, 4),
                     np.asarray(e["labels"], np.int64))
           for iid, e in ((k, entries[k]) for k in order)]
    return CocoBoxes(path, root, [by_cat[c] for c in category_ids], category_ids, out, data)


def coco_dict(images: Sequence[Mapping[str, Any]], class_names: Sequence[str]) -> dict:
    """A COCO JSON object.

    Args:
        images: per image ``{"file_name", "width", "height", "boxes": [n, 4] x1 y1 x2
            y2 pixels, "labels": [n] class index}``; ids are assigned from 1.
        class_names: category ``i + 1`` is ``class_names[i]``.
    """
    out_images, anns = [], []
    for iid, im in enumerate(images, start=1):
        out_images.append({"id": iid, "file_name": str(im["file_name"]),
                           "width": int(im["width"]), "height": int(im["height"])})
        for box, label in zip(np.asarray(im["boxes"], np.float64).reshape(-1, 4),
                              np.asarray(im["labels"]).reshape(-1)):
            x1, y1, x2, y2 = (float(v) for v in box)
            anns.append({"id": len(anns) + 1, "image_id": iid, "category_id": int(label) + 1,
                         "bbox": [x1, y1, x2 - x1, y2 - y1], "area": (x2 - x1) * (y2 - y1),
                         "iscrowd": 0})
    return {"images": out_images, "annotations": anns,
            "categories": [{"id": i + 1, "name": n} for i, n in enumerate(class_names)]}


# --------------------------------------------------------------------------- evaluation
def _ground_truth(coco: CocoBoxes) -> dict:
    """The COCO dataset dict pycocotools indexes: annotations numbered from 1, with
    an area and a crowd flag where the file has none."""
    return {"images": coco.data["images"], "categories": coco.data["categories"],
            "annotations": [dict(a, id=i + 1, area=a.get("area", a["bbox"][2] * a["bbox"][3]),
                                 iscrowd=a.get("iscrowd", 0))
                            for i, a in enumerate(coco.data["annotations"])]}


def _pycocotools_index(gt_data: dict):
    """A ``pycocotools.coco.COCO`` over ``gt_data`` (call with stdout redirected)."""
    from pycocotools.coco import COCO

    gt = COCO()
    gt.dataset = gt_data
    gt.createIndex()
    return gt


def coco_evaluate(coco: CocoBoxes, results: Sequence[Mapping[str, Any]]) -> Dict[str, Any]:
    """Detection quality from ``pycocotools``' ``COCOeval`` (box IoU).

    Args:
        coco: the ground truth.
        results: COCO result entries ``{"image_id", "category_id", "bbox": [x, y, w,
            h] pixels, "score"}``.

    Returns:
        ``{"AP", "AP50", "AP75", "per_class": {name: {"AP", "AP50", "instances"}},
        "images", "detections"}``: AP averaged over IoU 0.5:0.95 and at IoU 0.5
        (area ``all``, 100 detections per image); a class without ground truth has
        ``None``.
    """
    from pycocotools.cocoeval import COCOeval

    gt_data = _ground_truth(coco)
    counts = {c: 0 for c in coco.category_ids}
    for a in gt_data["annotations"]:
        if not a["iscrowd"]:
            counts[a["category_id"]] += 1
    with contextlib.redirect_stdout(io.StringIO()):  # pycocotools prints its progress
        gt = _pycocotools_index(gt_data)
        per_class = {n: {"AP": None, "AP50": None, "instances": counts[c]}
                     for n, c in zip(coco.class_names, coco.category_ids)}
        if not results or not gt_data["annotations"]:
            return {"AP": 0.0 if gt_data["annotations"] else None,
                    "AP50": 0.0 if gt_data["annotations"] else None, "AP75": None,
                    "per_class": per_class, "images": len(coco), "detections": len(results)}
        dt = gt.loadRes([dict(r) for r in results])
        ev = COCOeval(gt, dt, iouType="bbox")
        ev.evaluate()
        ev.accumulate()
        ev.summarize()
    precision = ev.eval["precision"]  # [IoU thresholds, recall, class, area, max dets]

    def mean(p):
        p = p[p > -1]
        return float(p.mean()) if p.size else None

    for k, (name, cid) in enumerate(zip(coco.class_names, coco.category_ids)):
        if counts[cid]:
            per_class[name].update(AP=mean(precision[:, :, k, 0, -1]),
                                   AP50=mean(precision[0, :, k, 0, -1]))
    return {"AP": float(ev.stats[0]), "AP50": float(ev.stats[1]), "AP75": float(ev.stats[2]),
            "per_class": per_class, "images": len(coco), "detections": len(results)}


def best_f1_threshold(coco: CocoBoxes, results: Sequence[Mapping[str, Any]],
                      iou: float = 0.5) -> Dict[str, Any]:
    """The score threshold at which ``results`` have the best F1 against ``coco``
    (a detection is right when ``pycocotools`` matches it to a box of its class at
    IoU >= ``iou``, area ``all``, 100 detections per image).

    Returns:
        ``{"score_threshold", "f1", "precision", "recall"}`` (threshold ``None`` and
        zeros when nothing is annotated, or no detection is right at any threshold).
    """
    none = {"score_threshold": None, "f1": 0.0, "precision": 0.0, "recall": 0.0}
    gt_data = _ground_truth(coco)
    if not results or not gt_data["annotations"]:
        return none
    ev = _matched(gt_data, [dict(r) for r in results], iou)
    scores, hits, positives = [], [], 0
    for entry in ev.evalImgs:
        if entry is None:
            continue
        positives += int((~np.asarray(entry["gtIgnore"], dtype=bool)).sum())
        keep = ~np.asarray(entry["dtIgnore"][0], dtype=bool)
        scores.extend(np.asarray(entry["dtScores"])[keep])
        hits.extend(np.asarray(entry["dtMatches"][0])[keep] > 0)
    if not scores or not positives:
        return none
    order = np.argsort(-np.asarray(scores), kind="stable")
    scores, hits = np.asarray(scores)[order], np.asarray(hits)[order]
    tp = np.cumsum(hits)
    precision, recall = tp / np.arange(1, len(hits) + 1), tp / positives
    f1 = 2 * precision * recall / np.maximum(precision + recall, 1e-12)
    last = np.r_[scores[1:] != scores[:-1], True]  # a threshold keeps all of its ties
    best = int(np.flatnonzero(last)[np.argmax(f1[last])])
    if not hits[best]:  # no right detection at all: no threshold is better than another
        return none
    return {"score_threshold": float(scores[best]), "f1": float(f1[best]),
            "precision": float(precision[best]), "recall": float(recall[best])}


#: The kinds of false detection :func:`detection_errors` tells apart (after Hoiem et
#: al., "Diagnosing error in object detectors", ECCV 2012).
FALSE_POSITIVE_KINDS = ("duplicate", "localization", "confusion", "background")
#: The overlap below which a false detection is not near a box (Hoiem et al.'s 0.1).
NEAR_IOU = 0.1


def _matched(gt_data: dict, results: List[dict], iou: float):
    """pycocotools' ``COCOeval`` of ``results`` (ids 1, 2, ... in list order) against
    ``gt_data``, evaluated at IoU ``iou`` alone, area ``all``, 100 detections per
    image."""
    from pycocotools.cocoeval import COCOeval

    with contextlib.redirect_stdout(io.StringIO()):  # pycocotools prints its progress
        gt = _pycocotools_index(gt_data)
        ev = COCOeval(gt, gt.loadRes(results), iouType="bbox")
        ev.params.iouThrs = np.array([iou])
        ev.params.areaRng, ev.params.areaRngLbl = [ev.params.areaRng[0]], ["all"]
        ev.evaluate()
    return ev


def _match(coco: CocoBoxes, results: Sequence[Mapping[str, Any]], score_threshold: float,
           iou: float):
    """pycocotools' matching of the results scoring at least ``score_threshold``:
    ``(kept, right, evaluated, missed, boxes)`` with ``kept`` the indices of those
    results, ``right`` / ``evaluated`` bool arrays over ``kept`` (matched to a box; among
    the 100 best of its image and class that ``COCOeval`` looks at), ``missed`` the
    boxes none matches and ``boxes`` the non-crowd annotations by image id."""
    kept = [i for i, r in enumerate(results) if r["score"] >= score_threshold]
    right, evaluated = np.zeros(len(kept), bool), np.zeros(len(kept), bool)
    gt_data = _ground_truth(coco)
    annotations = [a for a in gt_data["annotations"] if not a["iscrowd"]]
    boxes: Dict[int, list] = {}
    for a in annotations:
        boxes.setdefault(a["image_id"], []).append(a)
    if not kept or not annotations:
        return kept, right, evaluated, annotations, boxes
    ev = _matched(gt_data, [dict(results[i]) for i in kept], iou)
    found = set()
    for entry in ev.evalImgs:
        if entry is None:
            continue
        for d, m in zip(entry["dtIds"], np.asarray(entry["dtMatches"][0])):
            evaluated[d - 1] = True  # loadRes numbers the results 1, 2, ... in order
            if m > 0:
                right[d - 1] = True
                found.add(int(m))
    return kept, right, evaluated, [a for a in annotations if a["id"] not in found], boxes


def match_detections(coco: CocoBoxes, results: Sequence[Mapping[str, Any]],
                     score_threshold: float, iou: float = 0.5):
    """Which of ``results`` (COCO result entries) are right, and which boxes none of
    them finds, among the detections scoring at least ``score_threshold`` (the
    matching of :func:`detection_errors`).

    Returns:
        ``(right, missed)``: a bool array over ``results`` (``False`` below the
        threshold), and the missed boxes as ``{"image_id", "category_id", "bbox"}``
        (``[x, y, w, h]`` pixels).
    """
    kept, right_kept, _, missed, _ = _match(coco, results, score_threshold, iou)
    right = np.zeros(len(results), bool)
    right[kept] = right_kept
    return right, [{k: a[k] for k in ("image_id", "category_id", "bbox")} for a in missed]


def detection_errors(coco: CocoBoxes, results: Sequence[Mapping[str, Any]],
                     score_threshold: float, iou: float = 0.5) -> Dict[str, Any]:
    """What the detections scoring at least ``score_threshold`` get right and wrong,
    per frame: the true positives and the missed boxes (``pycocotools``' matching:
    a detection is right when matched to a box of its class at IoU >= ``iou``, area
    ``all``, 100 detections per image), and the false detections by kind:

    * ``duplicate``: IoU >= ``iou`` with a box of its class that a higher-scoring
      detection already took;
    * ``localization``: IoU in ``[0.1, iou)`` with a box of its class;
    * ``confusion``: IoU >= 0.1 with a box of another class only;
    * ``background``: IoU < 0.1 with every box.

    These are the errors a graph built from the detections carries: a miss is a
    missing node, a false detection a node that is not there.

    Returns:
        ``{"score_threshold", "iou", "frames", "objects_per_frame",
        "true_positives_per_frame", "missed_per_frame", "false_positives_per_frame",
        "false_positive_kinds": {kind: per frame}, "precision", "recall"}``
        (``precision`` / ``recall`` ``None`` without detections / boxes).
    """
    from pycocotools import mask as mask_utils

    frames = max(len(coco), 1)
    kept, right, evaluated, missed, boxes = _match(coco, results, score_threshold, iou)
    objects = sum(len(b) for b in boxes.values())
    kinds = dict.fromkeys(FALSE_POSITIVE_KINDS, 0)
    if not objects:  # nothing to find: every detection is on nothing
        kinds["background"] = len(kept)
    for i in np.flatnonzero(evaluated & ~right):
        r = results[kept[i]]
        image_boxes = boxes.get(r["image_id"], [])
        if not image_boxes:
            kinds["background"] += 1
            continue
        row = np.asarray(mask_utils.iou([r["bbox"]], [a["bbox"] for a in image_boxes],
                                        [0] * len(image_boxes))).reshape(-1)
        same = np.array([a["category_id"] == r["category_id"] for a in image_boxes], bool)
        own, other = row[same].max(initial=0.0), row[~same].max(initial=0.0)
        kinds["duplicate" if own >= iou else "localization" if own >= NEAR_IOU
              else "confusion" if other >= NEAR_IOU else "background"] += 1
    tp = int(right.sum())
    return {"score_threshold": float(score_threshold), "iou": float(iou), "frames": len(coco),
            "objects_per_frame": objects / frames, "true_positives_per_frame": tp / frames,
            "missed_per_frame": len(missed) / frames,
            "false_positives_per_frame": sum(kinds.values()) / frames,
            "false_positive_kinds": {k: v / frames for k, v in kinds.items()},
            "precision": tp / len(kept) if kept else None,
            "recall": tp / objects if objects else None}


def detection_results(coco: CocoBoxes, detections: Mapping[int, Any],
                      class_names: Sequence[str]) -> List[Dict[str, Any]]:
    """COCO result entries of :class:`~org_pyg.data.Detections` keyed by image id;
    a detection's class is matched to a category by name (case, spaces and
    hyphens ignored), and one of a class the file does not have is left out."""
    from .fcos import canonical

    cat_of = {canonical(n): c for n, c in zip(coco.class_names, coco.category_ids)}
    if not any(canonical(n) in cat_of for n in class_names):
        raise DataFileError(f"{coco.path}: categories: none of its names "
                            f"{coco.class_names} is a class of the detector "
                            f"({list(class_names)[:8]})")
    out = []
    for im in coco.images:
        det = detections.get(im.id)
        if det is None or not len(det):
            continue
        boxes = det.boxes_pixels((im.width, im.height))
        for (cx, cy, w, h), name, score in zip(boxes, det.class_names, det.scores):
            cid = cat_of.get(canonical(name))
            if cid is not None:
                out.append({"image_id": im.id, "category_id": cid, "score": float(score),
                            "bbox": [float(cx - w / 2), float(cy - h / 2), float(w), float(h)]})
    return out


def detect_coco(detector, coco: CocoBoxes, progress: bool = False) -> Dict[int, Any]:
    """Runs ``detector`` (an :class:`~org_pyg.detect.FCOSDetector`) on every image of
    ``coco``: its :class:`~org_pyg.data.Detections` keyed by image id.

    Raises:
        DataFileError: as :func:`detections_by_id`.
    """
    found = detector.detect_files([im.path for im in coco.images], progress=progress)
    return detections_by_id(coco, dict(found))


def detections_by_id(coco: CocoBoxes, found: Mapping[Any, Any]) -> Dict[int, Any]:
    """The detections of ``coco``'s images, keyed by image id, from ``found``
    (:class:`~org_pyg.data.Detections` keyed by image path; images it lacks are
    left out).

    Raises:
        DataFileError: naming an image whose detections are of another size than
            its entry.
    """
    found = {pathlib.Path(p).resolve(): det for p, det in found.items()}
    detections = {}
    for im in coco.images:
        det = found.get(pathlib.Path(im.path).resolve())
        if det is None:
            continue
        if tuple(det.image_size) != (im.width, im.height):
            raise DataFileError(f"{coco.path}: images: image {im.id} ({im.path}) is "
                                f"{det.image_size[0]}x{det.image_size[1]}, its entry says "
                                f"{im.width}x{im.height}")
        detections[im.id] = det
    return detections


def evaluate_detector(detector, coco: CocoBoxes, progress: bool = False) -> Dict[str, Any]:
    """Runs ``detector`` on every image of ``coco`` (:func:`detect_coco`) and measures
    it with :func:`coco_evaluate`."""
    detections = detect_coco(detector, coco, progress)
    return coco_evaluate(coco, detection_results(coco, detections, detector.class_names))
