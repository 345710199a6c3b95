"""detection_errors: true positives, misses and false detections by kind, on a
COCO file whose every case is known."""
import json

import numpy as np
import pytest
from PIL import Image

from org_pyg.detect.coco import FALSE_POSITIVE_KINDS, coco_dict, detection_errors, read_coco


@pytest.fixture
def coco(tmp_path):
    for name in ("a.png", "b.png"):
        Image.fromarray(np.zeros((100, 100, 3), np.uint8)).save(tmp_path / name)
    data = coco_dict([{"file_name": "a.png", "width": 100, "height": 100,
                       "boxes": [[10, 10, 30, 30], [60, 60, 90, 90]], "labels": [0, 1]},
                      {"file_name": "b.png", "width": 100, "height": 100,
                       "boxes": np.zeros((0, 4)), "labels": []}], ["cup", "lamp"])
    path = tmp_path / "boxes.json"
    path.write_text(json.dumps(data))
    return read_coco(path, tmp_path)


def result(image, cls, x1, y1, x2, y2, score):
    return {"image_id": image, "category_id": cls + 1, "score": score,
            "bbox": [x1, y1, x2 - x1, y2 - y1]}


RESULTS = [
    result(1, 0, 10, 10, 30, 30, 0.9),   # the cup: found
    result(1, 0, 11, 11, 31, 31, 0.8),   # the cup again: duplicate
    result(1, 1, 10, 10, 30, 30, 0.7),   # a lamp where the cup is: confusion
    result(1, 0, 20, 20, 45, 45, 0.6),   # IoU 100 / 925 with the cup: localization
    result(1, 1, 0, 70, 5, 75, 0.55),    # nothing there: background
    result(1, 1, 60, 60, 90, 90, 0.2),   # the lamp, below the threshold: it is missed
    result(2, 0, 40, 40, 60, 60, 0.9),   # an image without boxes: background
]


def test_every_kind_is_counted_per_frame(coco):
    e = detection_errors(coco, RESULTS, score_threshold=0.5)
    assert e["frames"] == 2 and e["objects_per_frame"] == 1.0
    assert e["true_positives_per_frame"] == 0.5 and e["missed_per_frame"] == 0.5
    assert e["false_positive_kinds"] == {"duplicate": 0.5, "localization": 0.5,
                                         "confusion": 0.5, "background": 1.0}
    assert e["false_positives_per_frame"] == 2.5
    assert e["precision"] == pytest.approx(1 / 6) and e["recall"] == 0.5
    assert tuple(e["false_positive_kinds"]) == FALSE_POSITIVE_KINDS


def test_the_threshold_decides_what_counts(coco):
    low = detection_errors(coco, RESULTS, score_threshold=0.1)
    assert low["true_positives_per_frame"] == 1.0 and low["missed_per_frame"] == 0.0
    assert low["false_positives_per_frame"] == 2.5
    # a stricter IoU turns the duplicate's neighbour into a localization error
    strict = detection_errors(coco, RESULTS, score_threshold=0.5, iou=0.95)
    assert strict["true_positives_per_frame"] == 0.5
    assert strict["false_positive_kinds"]["localization"] == 1.0
    assert strict["false_positive_kinds"]["duplicate"] == 0.0


def test_no_detections_and_no_boxes(coco, tmp_path):
    none = detection_errors(coco, RESULTS, score_threshold=0.95)
    assert none["missed_per_frame"] == 1.0 and none["false_positives_per_frame"] == 0.0
    assert none["precision"] is None and none["recall"] == 0.0
    empty = coco_dict([{"file_name": "b.png", "width": 100, "height": 100,
                        "boxes": np.zeros((0, 4)), "labels": []}], ["cup", "lamp"])
    path = tmp_path / "empty.json"
    path.write_text(json.dumps(empty))
    e = detection_errors(read_coco(path, tmp_path), [result(1, 0, 1, 1, 9, 9, 0.9)], 0.5)
    assert e["false_positive_kinds"]["background"] == 1.0 and e["recall"] is None


def test_match_detections_names_the_right_ones_and_the_missed_boxes(coco):
    from org_pyg.detect.coco import match_detections

    right, missed = match_detections(coco, RESULTS, score_threshold=0.5)
    assert right.tolist() == [True, False, False, False, False, False, False]
    assert missed == [{"image_id": 1, "category_id": 2, "bbox": [60.0, 60.0, 30.0, 30.0]}]
    right, missed = match_detections(coco, RESULTS, score_threshold=0.1)
    assert right.tolist() == [True, False, False, False, False, True, False] and missed == []
    right, missed = match_detections(coco, RESULTS, score_threshold=0.99)
    assert not right.any() and len(missed) == 2
