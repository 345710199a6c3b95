"""org_pyg._io: the one atomic-write helper, and callers that go through it."""
import json
import os
import stat

import numpy as np
import pytest

from org_pyg import _io
from org_pyg._io import atomic_open, atomic_write, atomic_write_json


def leftovers(folder):
    return sorted(p.name for p in folder.iterdir() if p.name.endswith(".tmp"))


def test_writes_bytes_and_text(tmp_path):
    p = atomic_write(tmp_path / "a.bin", b"\x00\x01\xff")
    assert p == tmp_path / "a.bin"
    assert p.read_bytes() == b"\x00\x01\xff"
    q = atomic_write(tmp_path / "b.txt", "mean 1.5\n° done\n")
    assert q.read_bytes() == "mean 1.5\n° done\n".encode("utf-8")  # UTF-8, no \r\n
    atomic_write(q, "é", encoding="latin-1")
    assert q.read_bytes() == b"\xe9"
    assert leftovers(tmp_path) == []
    with pytest.raises(TypeError, match="bytes or str"):
        atomic_write(tmp_path / "c", 3)
    assert not (tmp_path / "c").exists()


def test_json_ends_with_newline(tmp_path):
    p = atomic_write_json(tmp_path / "r.json", {"b": 1, "a": [1, 2]}, indent=2, sort_keys=True)
    assert p.read_text() == json.dumps({"a": [1, 2], "b": 1}, indent=2) + "\n"
    assert json.loads(p.read_text()) == {"a": [1, 2], "b": 1}


def test_replaces_and_creates_parents(tmp_path):
    p = tmp_path / "x" / "y" / "f.txt"
    atomic_write(p, "old")
    atomic_write(p, "new")
    assert p.read_text() == "new"
    assert leftovers(p.parent) == []


def test_permissions_like_open(tmp_path):
    if os.name != "posix":
        pytest.skip("POSIX modes")
    plain = tmp_path / "plain"
    plain.write_text("x")
    p = atomic_write(tmp_path / "atomic", "x")
    assert stat.S_IMODE(p.stat().st_mode) == stat.S_IMODE(plain.stat().st_mode)


def test_unserialisable_json_leaves_old_file(tmp_path):
    p = atomic_write_json(tmp_path / "r.json", {"v": 1})
    with pytest.raises(TypeError):
        atomic_write_json(p, {"v": object()})
    assert json.loads(p.read_text()) == {"v": 1}
    assert leftovers(tmp_path) == []


def test_failure_mid_write_keeps_old_file(tmp_path):
    p = atomic_write(tmp_path / "f.bin", b"old")
    seen = []
    with pytest.raises(RuntimeError, match="boom"):
        with atomic_open(p) as f:
            f.write(b"half of the new")
            f.flush()
            seen.append(f.name)
            raise RuntimeError("boom")
    assert p.read_bytes() == b"old"
    assert not os.path.exists(seen[0])
    assert leftovers(tmp_path) == []


def test_failed_replace_keeps_old_file(tmp_path, monkeypatch):
    p = atomic_write(tmp_path / "f.txt", "old")
    calls = []

    def broken(src, dst):
        calls.append((src, dst))
        raise OSError("disk says no")

    monkeypatch.setattr(_io.os, "replace", broken)
    with pytest.raises(OSError, match="disk says no"):
        atomic_write(p, "new")
    monkeypatch.undo()
    assert len(calls) == 1 and os.fspath(calls[0][1]) == os.fspath(p)
    assert p.read_text() == "old"
    assert leftovers(tmp_path) == []


def test_temp_file_lives_next_to_the_target(tmp_path):
    p = tmp_path / "sub" / "target.npz"
    with atomic_open(p) as f:
        tmp = f.name
        assert os.path.dirname(tmp) == os.fspath(p.parent)
        name = os.path.basename(tmp)
        assert name.startswith(".target.npz.") and name.endswith(".tmp")
        assert os.path.exists(tmp) and not p.exists()  # not published before the block ends
        f.write(b"data")
    assert p.read_bytes() == b"data" and not os.path.exists(tmp)


def test_no_overwrite(tmp_path):
    p = atomic_write(tmp_path / "f.txt", "first", overwrite=False)
    with pytest.raises(FileExistsError):
        atomic_write(p, "second", overwrite=False)
    assert p.read_text() == "first"
    assert leftovers(tmp_path) == []


def test_no_overwrite_without_hard_links(tmp_path, monkeypatch):
    def no_links(src, dst):
        raise OSError("links not supported")

    monkeypatch.setattr(_io.os, "link", no_links)
    p = atomic_write(tmp_path / "f.txt", "first", overwrite=False)
    assert p.read_text() == "first"
    with pytest.raises(FileExistsError):
        atomic_write(p, "second", overwrite=False)
    assert p.read_text() == "first"
    assert leftovers(tmp_path) == []


def test_only_binary_or_text_modes(tmp_path):
    with pytest.raises(ValueError, match="mode"):
        with atomic_open(tmp_path / "f", "ab"):
            pass
    assert list(tmp_path.iterdir()) == []


# ---------------------------------------------------------------- through callers
def test_save_npz_goes_through_the_helper(tmp_path, monkeypatch):
    from org_pyg.data import Detections, load_npz, save_npz

    det = Detections(boxes=np.array([[0.5, 0.4, 0.2, 0.3]], np.float32),
                     scores=np.array([0.9], np.float32), class_ids=np.array([3]),
                     class_names=["chair"], image_size=(64, 48))
    f = tmp_path / "d" / "frame.npz"
    save_npz(f, det)
    back = load_npz(f)
    assert back.class_names == ["chair"] and back.image_size == (64, 48)
    np.testing.assert_allclose(back.boxes, det.boxes, atol=1e-6)
    before = f.read_bytes()

    monkeypatch.setattr(_io.os, "replace", lambda *a: (_ for _ in ()).throw(OSError("full")))
    with pytest.raises(OSError, match="full"):
        save_npz(f, Detections.empty((64, 48)))
    monkeypatch.undo()
    assert f.read_bytes() == before  # the old file survives a failed write
    assert leftovers(f.parent) == []


def test_save_checkpoint_keeps_previous_through_the_helper(tmp_path, monkeypatch):
    from org_pyg.train.checkpoint import load_checkpoint, save_checkpoint

    last = tmp_path / "ck" / "last.pt"
    save_checkpoint({"epoch": 1}, last)
    save_checkpoint({"epoch": 2}, last)
    assert load_checkpoint(last) == {"epoch": 2}
    assert load_checkpoint(last.with_name("prev.pt")) == {"epoch": 1}
    assert leftovers(last.parent) == []

    real = _io.os.replace

    def fail_publish(src, dst):  # prev.pt becomes a copy of last.pt; the publish fails
        if os.fspath(dst).endswith("last.pt"):
            raise OSError("crash before publish")
        return real(src, dst)

    monkeypatch.setattr(_io.os, "replace", fail_publish)
    with pytest.raises(OSError, match="crash before publish"):
        save_checkpoint({"epoch": 3}, last)
    monkeypatch.undo()
    assert load_checkpoint(last) == {"epoch": 2}  # last.pt was never missing
    assert load_checkpoint(last.with_name("prev.pt")) == {"epoch": 2}
    assert leftovers(last.parent) == []

    def fail_rotation(src, dst):
        if os.fspath(dst).endswith("prev.pt"):
            raise OSError("crash in the rotation")
        return real(src, dst)

    monkeypatch.setattr(os, "replace", fail_rotation)
    with pytest.raises(OSError, match="crash in the rotation"):
        save_checkpoint({"epoch": 4}, last)
    monkeypatch.undo()
    assert load_checkpoint(last) == {"epoch": 2} and leftovers(last.parent) == []
