r"""RIO10's pose text format, read and written so that predictions go to the
official RIO10 evaluation unchanged.

One frame a line, seven numbers after the frame name, separated by whitespace::

    seq01_02/frame-000000 qw qx qy qz tx ty tz

``q = [qw, qx, qy, qz]`` is the rotation and ``t = [tx, ty, tz]`` the camera centre
(metres) of the **camera-to-world** pose of frame ``frame-000000`` in sequence
``seq01_02``. The same format holds ground truth and predictions.

Reading skips blank lines and lines starting with ``#``; anything else that does
not parse raises :class:`~org_pyg._errors.DataFileError` (a ``ValueError``) naming
the file and line number.
"""
from __future__ import annotations

import io
import math
import os
import re
from pathlib import Path
from typing import List, Sequence, Tuple, Union

import numpy as np

from .._errors import DataFileError
from .._io import atomic_write
from ..data._files import read_text
from ..geometry import matrix_to_tq, normalize_quaternion, tq_to_matrix

__all__ = ["FRAME_NAME", "frame_name", "parse_frame_name", "read_poses", "write_poses"]

PathLike = Union[str, os.PathLike]

#: A RIO10 frame name: ``seqXX_YY/frame-NNNNNN``.
FRAME_NAME = re.compile(r"^seq(\d{2})_(\d{2})/frame-(\d{6})$")


def frame_name(sequence: str, frame: Union[int, str]) -> str:
    """``frame_name("seq01_02", 7) == "seq01_02/frame-000007"``; ``frame`` may also
    be a file name such as ``"frame-000007.color.jpg"``."""
    if not re.fullmatch(r"seq\d{2}_\d{2}", str(sequence)):
        raise ValueError(f"sequence must look like 'seqXX_YY', got {sequence!r}")
    if isinstance(frame, str):
        m = re.match(r"^(?:frame-)?(\d{6})(?:\..*)?$", Path(frame).name)
        if m is None:
            raise ValueError(f"frame must be an index or a name like 'frame-NNNNNN...', "
                             f"got {frame!r}")
        index = int(m.group(1))
    else:
        index = int(frame)
    if not 0 <= index <= 999999:
        raise ValueError(f"frame index must be in 0..999999, got {index}")
    return f"{sequence}/frame-{index:06d}"


def parse_frame_name(name: str) -> Tuple[str, int]:
    """``"seq01_02/frame-000007"`` → ``("seq01_02", 7)``."""
    m = FRAME_NAME.match(name)
    if m is None:
        raise ValueError(f"not a RIO10 frame name 'seqXX_YY/frame-NNNNNN': {name!r}")
    return f"seq{m.group(1)}_{m.group(2)}", int(m.group(3))


def read_poses(path: PathLike, as_matrix: bool = True, check_names: bool = True,
               ) -> Tuple[List[str], Union[np.ndarray, Tuple[np.ndarray, np.ndarray]]]:
    r"""Reads a RIO10 pose file (ground truth or predictions).

    Args:
        path: the text file.
        as_matrix (bool): return ``[N, 4, 4]`` camera-to-world matrices; with
            ``False`` return ``(t [N, 3], q [N, 4])`` exactly as written (``q`` not
            renormalised).
        check_names (bool): require names of the form ``seqXX_YY/frame-NNNNNN``.

    Returns:
        ``(names, poses)``: the frame names in file order and their poses
        (float64).

    Raises:
        FileNotFoundError: no such file.
        DataFileError: (a ValueError) naming ``path`` and the line number, for
            text that is not UTF-8, a line without exactly 8 fields, a bad frame
            name, a number that does not parse or is not finite, a zero quaternion
            (norm below 1e-6), or a frame listed twice.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"RIO10 pose file not found: {path} (expected lines "
                                f"'seqXX_YY/frame-NNNNNN qw qx qy qz tx ty tz')")
    names: List[str] = []
    rows: List[List[float]] = []
    seen = {}
    content = read_text(path, "lines 'seqXX_YY/frame-NNNNNN qw qx qy qz tx ty tz'")
    for lineno, line in enumerate(io.StringIO(content, newline=None), start=1):
        text = line.strip()
        if not text or text.startswith("#"):
            continue
        where = f"{path}, line {lineno}"
        parts = text.split()
        if len(parts) != 8:
            raise DataFileError(f"{where}: expected 8 fields 'seqXX_YY/frame-NNNNNN qw qx qy "
                                f"qz tx ty tz', got {len(parts)}: {text!r}")
        name = parts[0]
        if check_names and FRAME_NAME.match(name) is None:
            raise DataFileError(f"{where}: frame name must look like "
                                f"'seqXX_YY/frame-NNNNNN', got {name!r}")
        try:
            values = [float(p) for p in parts[1:]]
        except ValueError:
            raise DataFileError(f"{where}: could not parse the numbers of {text!r}") from None
        if not all(math.isfinite(x) for x in values):
            raise DataFileError(f"{where}: non-finite value in {text!r}")
        if _norm(values[:4]) < 1e-6:
            raise DataFileError(f"{where}: quaternion qw qx qy qz is zero in {text!r}")
        if name in seen:
            raise DataFileError(f"{where}: frame {name!r} already given on line {seen[name]}")
        seen[name] = lineno
        names.append(name)
        rows.append(values)
    data = np.asarray(rows, dtype=np.float64).reshape(-1, 7)
    q, t = data[:, :4], data[:, 4:]
    if as_matrix:
        # scaled to a largest component of 1 first: a norm of huge components overflows
        return names, tq_to_matrix(t, q / np.abs(q).max(axis=1, keepdims=True))
    return names, (t, q)


def _norm(v: Sequence[float]) -> float:
    """The Euclidean norm of finite ``v`` without overflow or underflow."""
    m = max(abs(x) for x in v)
    return 0.0 if m == 0 else m * math.sqrt(math.fsum((x / m) ** 2 for x in v))


def _format(x: float) -> str:
    return repr(float(x))  # shortest text that reads back to the same float


def write_poses(path: PathLike, names: Sequence[str], poses, skip_missing: bool = True,
                check_names: bool = True) -> int:
    r"""Writes poses in RIO10's text format, one line per frame, in the given order.

    Args:
        path: output file (parent folders are created).
        names: frame names ``seqXX_YY/frame-NNNNNN``, ``[N]``.
        poses: camera-to-world poses ``[N, 4, 4]`` (NumPy or torch), or a pair
            ``(t [N, 3], q [N, 4])`` with quaternions ``[w, x, y, z]``.
            Quaternions are written normalised with ``qw >= 0``. Numbers are
            written with full precision, so :func:`read_poses` gives back the
            same values.
        skip_missing (bool): leave out frames whose pose is not finite (missing
            predictions; the evaluation counts an absent frame as a failure);
            ``False`` raises instead.
        check_names (bool): require names of the form ``seqXX_YY/frame-NNNNNN``.

    Returns:
        the number of lines written.
    """
    names = list(names)
    if isinstance(poses, (tuple, list)) and len(poses) == 2:
        t, q = (np.asarray(p.detach().cpu() if hasattr(p, "detach") else p, dtype=np.float64)
                for p in poses)
        if t.ndim != 2 or t.shape[1] != 3 or q.shape != (t.shape[0], 4):
            raise ValueError(f"poses: expected (t [N, 3], q [N, 4]), got shapes {t.shape} "
                             f"and {q.shape}")
    else:
        T = np.asarray(poses.detach().cpu() if hasattr(poses, "detach") else poses,
                       dtype=np.float64)
        if T.ndim != 3 or T.shape[1:] not in ((4, 4), (3, 4)):
            raise ValueError(f"poses: expected camera-to-world matrices [N, 4, 4] or a "
                             f"(t, q) pair, got shape {T.shape}")
        finite = np.isfinite(T).reshape(len(T), -1).all(axis=1)
        t = np.full((len(T), 3), np.nan)
        q = np.full((len(T), 4), np.nan)
        if finite.any():
            t[finite], q[finite] = matrix_to_tq(T[finite])
    if len(names) != len(t):
        raise ValueError(f"names has {len(names)} entries but poses has {len(t)}")
    dup = {}
    for i, name in enumerate(names):
        if not isinstance(name, str) or (check_names and FRAME_NAME.match(name) is None):
            raise ValueError(f"names[{i}]: frame name must look like 'seqXX_YY/frame-NNNNNN', "
                             f"got {name!r}")
        if name in dup:
            raise ValueError(f"names[{i}]: frame {name!r} repeats names[{dup[name]}]")
        dup[name] = i
    ok = np.isfinite(t).all(axis=1) & np.isfinite(q).all(axis=1)
    if ok.any():
        q[ok] = normalize_quaternion(q[ok])
    if not skip_missing and not ok.all():
        bad = int(np.flatnonzero(~ok)[0])
        raise ValueError(f"poses[{bad}] ({names[bad]}) is not finite; pass skip_missing=True "
                         f"to leave missing predictions out")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    lines = [" ".join([names[i], *(_format(x) for x in q[i]), *(_format(x) for x in t[i])])
             for i in np.flatnonzero(ok)]
    atomic_write(path, "".join(line + "\n" for line in lines))
    return len(lines)
