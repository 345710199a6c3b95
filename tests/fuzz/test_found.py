"""The failures the fuzz tests found, each pinned as a plain example: the reader
now raises a DataFileError (or the configuration's own error) naming the file,
or loads the file correctly."""
import numpy as np
import pytest

from org_pyg._errors import DataFileError, InputError
from org_pyg.cli import main
from org_pyg.data import load_npz
from org_pyg.data.datasets.common import read_pose_file
from org_pyg.data.datasets.rio10 import read_instance_labels, read_intrinsics
from org_pyg.data.datasets.robotcar import read_ins, read_timestamps
from org_pyg.data.datasets.seven_scenes import read_split_file
from org_pyg.data.stats import read_pose_stats
from org_pyg.eval.rio10_format import read_poses
from org_pyg.experiments.ablation.grid import AblationError, load_grid
from org_pyg.train.config import ConfigError, load_config

from .readers import BY_NAME, good_file


def _raises(exc, fn, path, *needles):
    with pytest.raises(exc) as e:
        fn(path)
    msg = str(e.value)
    assert str(path) in msg and "\n" not in msg, msg
    for needle in needles:
        assert needle in msg, msg
    return msg


@pytest.mark.parametrize("encoding", ["utf-16", "latin-1", "utf-32"])
@pytest.mark.parametrize("fn,name,text", [
    (read_pose_file, "frame.pose.txt", "1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1 # é\n"),
    (read_split_file, "TrainSplit.txt", "sequence1 é\n"),
    (read_intrinsics, "intrinsics.txt", "seq01_01 1 2 3 4 # é\n"),
    (read_instance_labels, "instances.txt", "1 chaise é\n"),
    (read_timestamps, "stereo.timestamps", "1 é\n"),
    (read_pose_stats, "pose_stats.txt", "0 0 0\n1 1 1\n# é\n"),
    (read_poses, "poses.txt", "# é\n"),
])
def test_text_in_another_encoding_is_an_error_naming_the_file(tmp_path, fn, name, text,
                                                              encoding):
    path = tmp_path / name
    path.write_bytes(text.encode(encoding))
    _raises(DataFileError, fn, path, "not UTF-8 text")


def test_a_utf8_byte_order_mark_is_read(tmp_path):
    path = tmp_path / "TrainSplit.txt"
    path.write_bytes("sequence1\n".encode("utf-8-sig"))
    assert read_split_file(path) == ["seq-01"]


@pytest.mark.parametrize("line", ["99999999999999999999999 1", "9" * 5000 + " 1", "-5 1",
                                  "1_000 1", "\u0663\u0661 1"])
def test_a_timestamp_outside_int64_or_not_ascii_digits_is_an_error(tmp_path, line):
    path = tmp_path / "stereo.timestamps"
    path.write_text(f"1417176000000000 1\n{line}\n")
    _raises(DataFileError, read_timestamps, path, "line 2", "timestamp")


def _ins(tmp_path, **change):
    good = good_file(BY_NAME["RobotCar gps/ins.csv"]).decode()
    header, first, *rest = good.splitlines()
    cols = header.split(",")
    row = first.split(",")
    for k, v in change.items():
        row[cols.index(k)] = v
    path = tmp_path / "ins.csv"
    path.write_text("\n".join([header, ",".join(row), *rest]) + "\n")
    return path


@pytest.mark.parametrize("field,value", [("yaw", "nan"), ("northing", "inf"),
                                         ("timestamp", "-1"), ("timestamp", "\u00b2"),
                                         ("timestamp", "9" * 25), ("timestamp", "9" * 5000)])
def test_ins_values_that_are_not_finite_or_not_timestamps_are_errors(tmp_path, field, value):
    _raises(DataFileError, read_ins, _ins(tmp_path, **{field: value}), "line 2",
            f"field {field!r}")


def test_ins_csv_with_a_field_beyond_the_csv_limit_is_an_error(tmp_path):
    path = _ins(tmp_path, yaw="x" * 200_000)
    _raises(DataFileError, read_ins, path)


@pytest.mark.parametrize("line", ["seq01_01 nan 756 270 490", "seq01_01 -756 756 270 490",
                                  "seq01_01 756 0 270 490", "seq01_01 756 756 inf 490"])
def test_intrinsics_that_are_not_finite_or_not_positive_are_errors(tmp_path, line):
    path = tmp_path / "intrinsics.txt"
    path.write_text(line + "\n")
    _raises(DataFileError, read_intrinsics, path, "line 1", "fx, fy > 0")


def test_a_huge_rio10_quaternion_gives_its_rotation_not_the_identity(tmp_path):
    path = tmp_path / "poses.txt"
    path.write_text("seq01_02/frame-000000 1e300 1e300 0 0 0 0 0\n"
                    "seq01_02/frame-000001 1.3e154 1.3e154 0 0 0 0 0\n")
    _, T = read_poses(path)
    quarter_turn_about_x = np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]])
    np.testing.assert_allclose(np.asarray(T)[:, :3, :3], [quarter_turn_about_x] * 2,
                               atol=1e-12)


def test_npz_names_that_are_not_utf8_bytes_are_an_error_naming_the_field(tmp_path):
    path = tmp_path / "frame.npz"
    np.savez(path, bbox=np.ones((1, 5)), idx=np.array([1]), label_nm=np.array([b"\xff\xfe"]))
    _raises(DataFileError, load_npz, path, "field 'label_nm'", "not UTF-8")


def test_npz_pickled_field_is_named(tmp_path):
    path = tmp_path / "frame.npz"
    np.savez(path, bbox=np.ones((1, 5)), idx=np.array([1]),
             label_nm=np.array([{"a": 1}], dtype=object))
    _raises(DataFileError, load_npz, path, "field 'label_nm' is a pickled object array")


def test_npz_image_size_message_is_one_line(tmp_path):
    path = tmp_path / "frame.npz"
    np.savez(path, bbox=np.ones((1, 5)), idx=np.array([1]), label_nm=np.array(["a"]),
             image_size=np.array([[160], [120]]))
    _raises(DataFileError, load_npz, path, "field 'image_size'", "[[160], [120]]")


@pytest.mark.parametrize("member_flag,needle", [(0x1, "encrypted"), (None, "compression")])
def test_npz_member_flagged_encrypted_or_of_unknown_compression_is_an_error(
        tmp_path, member_flag, needle):
    path = tmp_path / "frame.npz"
    np.savez(path, bbox=np.ones((1, 5)), idx=np.array([1]), label_nm=np.array(["a"]))
    data = bytearray(path.read_bytes())
    local = data.index(b"PK\x03\x04")  # the first member's local header
    central = data.index(b"PK\x01\x02")  # and its central directory entry
    if member_flag is not None:  # general-purpose flags: zipfile refuses to decrypt
        data[local + 6] |= member_flag
        data[central + 8] |= member_flag
    else:  # compression method 99 (AES), which zipfile does not implement
        data[local + 8] = data[central + 10] = 99
    path.write_bytes(bytes(data))
    _raises(DataFileError, load_npz, path, "not an npz archive", needle)


def test_an_image_header_claiming_400_million_pixels_is_an_error(tmp_path):
    import struct
    import zlib

    from org_pyg.data.datasets.common import read_image_size

    from .strategies import png_bytes

    data = bytearray(png_bytes(np.zeros((4, 4), np.uint8)))
    i = data.index(b"IHDR")
    data[i + 4:i + 12] = struct.pack(">II", 20000, 20000)  # PIL's DecompressionBombError
    data[i + 17:i + 21] = struct.pack(">I", zlib.crc32(bytes(data[i:i + 17])))
    path = tmp_path / "frame.color.png"
    path.write_bytes(bytes(data))
    _raises(DataFileError, read_image_size, path, "could not be read as an image",
            "decompression bomb")


# --------------------------------------------------------------------------- YAML
HOSTILE = {
    "deep": "model: {kwargs: {a: " + "[" * 1000 + "]" * 1000 + "}}\n",
    "self-alias": "model:\n  kwargs: &a {x: *a}\n",
    "alias bomb": "model:\n  kwargs:\n    a: &a [1, 1, 1, 1, 1, 1, 1, 1, 1, 1]\n"
                  + "".join(f"    {c}: &{c} [{', '.join([f'*{p}'] * 10)}]\n"
                            for p, c in zip("abcdefgh", "bcdefghi")),
}


@pytest.mark.parametrize("kind", sorted(HOSTILE))
def test_hostile_yaml_is_an_error_naming_the_config(tmp_path, kind):
    path = tmp_path / "config.yaml"
    path.write_text(HOSTILE[kind])
    _raises(ConfigError, load_config, path)


@pytest.mark.parametrize("value", ["[", "'unclosed", "!!python/object/apply:os.system [ls]",
                                   "[" * 1000, "&a [*a]", "\x1f", "9" * 5000, "2001-13-45",
                                   "{a: 2001-02-29}", "!!float x"])
def test_an_override_that_is_not_yaml_is_an_error_naming_it(value):
    with pytest.raises(ConfigError) as e:
        load_config(None, [f"model.kwargs={value}"])
    assert f"--set model.kwargs={value}" in str(e.value) and "\n" not in str(e.value)


def test_config_yaml_errors_are_one_line(tmp_path):
    path = tmp_path / "config.yaml"
    path.write_text("epochs: 3\n  model: [\n")
    _raises(ConfigError, load_config, path, "not valid YAML")


@pytest.mark.parametrize("text,needle", [
    ("cells:\n  - {name: a, 1: x, b: y}\n", "unknown key(s) ['1', 'b']"),
    ("cells: [\n", "not valid YAML"),
    (b"\xff\xfecells: []\n", "not UTF-8 text"),
])
def test_grid_files_that_are_not_yaml_or_have_odd_keys_are_errors(tmp_path, text, needle):
    path = tmp_path / "grid.yaml"
    path.write_bytes(text if isinstance(text, bytes) else text.encode())
    _raises(AblationError, load_grid, path, needle)


# --------------------------------------------------------------------------- no code runs
PAYLOADS = [
    "!!python/object/apply:os.system ['touch {marker}']\n",
    "epochs: !!python/object/apply:os.system ['touch {marker}']\n",
    "model: !!python/object/new:subprocess.Popen [['touch', '{marker}']]\n",
]


@pytest.mark.parametrize("payload", PAYLOADS)
def test_a_python_tag_in_a_config_runs_nothing_and_names_the_file(tmp_path, payload):
    marker = tmp_path / "marker"
    path = tmp_path / "config.yaml"
    path.write_text(payload.format(marker=marker))
    msg = _raises(ConfigError, load_config, path, "not valid YAML", "nothing was run")
    assert "python/object" in msg
    assert not marker.exists()


@pytest.mark.parametrize("payload", PAYLOADS)
def test_a_python_tag_in_a_grid_runs_nothing_and_names_the_file(tmp_path, payload):
    marker = tmp_path / "marker"
    path = tmp_path / "grid.yaml"
    path.write_text("cells:\n  - " + payload.format(marker=marker))
    _raises(AblationError, load_grid, path, "nothing was run")
    assert not marker.exists()


@pytest.mark.parametrize("command", ["train", "eval"])
def test_the_cli_refuses_a_config_with_a_python_tag_in_one_line(tmp_path, capsys, command):
    marker = tmp_path / "marker"
    path = tmp_path / "config.yaml"
    path.write_text("epochs: 1\n" + PAYLOADS[1].replace("epochs", "optim").format(
        marker=marker))
    argv = [command, "--config", str(path)]
    if command == "eval":
        argv += ["--checkpoint", str(tmp_path / "none.pt")]
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert err.startswith(f"org-pyg {command}: error: {path}: not valid YAML")
    assert err.count("\n") == 1 and "Traceback" not in err
    assert not marker.exists()


def test_the_cli_refuses_an_override_with_a_python_tag_in_one_line(tmp_path, capsys):
    marker = tmp_path / "marker"
    override = f"model.kwargs=!!python/object/apply:os.system ['touch {marker}']"
    assert main(["train", "--config", "synthetic/orgonly", "--set", override]) == 1
    err = capsys.readouterr().err
    assert err.startswith(f"org-pyg train: error: --set {override}: not valid YAML")
    assert err.count("\n") == 1 and "Traceback" not in err
    assert not marker.exists()


def test_the_errors_are_input_errors_and_value_errors():
    assert issubclass(DataFileError, InputError) and issubclass(DataFileError, ValueError)
