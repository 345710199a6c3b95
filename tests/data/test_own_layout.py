"""A scene of one's own in the 7-Scenes layout: its camera from `intrinsics.txt`,
`.color.jpg` frames, and a frame of another orientation named with the option."""
import os

import cv2
import numpy as np
import pytest
import torch

from org_pyg._errors import DataFileError
from org_pyg.data.datasets import SevenScenes
from org_pyg.data.datasets.seven_scenes import INTRINSICS
from tests.data.fixtures import make_seven_scenes


def test_intrinsics_come_from_the_scene_file_when_there(tmp_path):
    out = make_seven_scenes(tmp_path, frames=2)
    ds = SevenScenes(tmp_path, "chess", "train")
    assert ds.intrinsics(0)[0, 0] == INTRINSICS[0] == 525.0
    (out["scene_dir"] / "intrinsics.txt").write_text("# my phone, 32x24\n30.5 31 16 12.5\n")
    K = SevenScenes(tmp_path, "chess", "train").intrinsics(1)
    np.testing.assert_array_equal(K, [[30.5, 0, 16], [0, 31, 12.5], [0, 0, 1]])
    for bad in ("30 31 16\n", "0 31 16 12\n", "nan 1 2 3\n", "1 2 3 4\n5 6 7 8\n"):
        (out["scene_dir"] / "intrinsics.txt").write_text(bad)
        with pytest.raises(DataFileError, match="intrinsics.txt: expected one line 'fx fy"):
            SevenScenes(tmp_path, "chess", "train").intrinsics(0)


def test_jpeg_frames_are_read_like_png(tmp_path):
    out = make_seven_scenes(tmp_path, frames=2)
    png = SevenScenes(tmp_path, "chess", "test", image_size=None, pixel_stats=None)
    want = png[1].image
    for row in out["frames"]["test"]:
        path = row[2]
        img = cv2.imread(path)
        cv2.imwrite(path.replace(".png", ".jpg"), img, [cv2.IMWRITE_JPEG_QUALITY, 100])
        os.remove(path)
    jpg = SevenScenes(tmp_path, "chess", "test", image_size=None, pixel_stats=None)
    assert [p.endswith(".color.jpg") for p in jpg.image_paths] == [True, True]
    np.testing.assert_array_equal(jpg.poses, png.poses)
    assert torch.allclose(jpg[1].image, want, atol=0.05)  # JPEG, near-lossless
    cv2.imwrite(out["frames"]["test"][0][2], cv2.imread(jpg.image_paths[0]))  # both again
    with pytest.raises(DataFileError, match="both as .color.png and .color.jpg"):
        SevenScenes(tmp_path, "chess", "test")


def test_a_frame_of_another_orientation_is_named_with_the_option(tmp_path):
    out = make_seven_scenes(tmp_path, frames=3, size=(32, 24))
    odd = out["frames"]["train"][2][2]
    cv2.imwrite(odd, np.zeros((32, 24, 3), np.uint8))  # portrait among landscape
    ds = SevenScenes(tmp_path, "chess", "train", image_size=16, pixel_stats=None)
    assert ds[1].image.shape == (3, 16, 21)
    with pytest.raises(DataFileError) as e:
        ds[2]
    msg = str(e.value)
    assert odd in msg and "portrait" in msg and "landscape" in msg
    assert "dataset.image_size" in msg and out["frames"]["train"][0][2] in msg
