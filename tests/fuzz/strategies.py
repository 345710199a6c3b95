"""Mutations of the files users give the package, as hypothesis strategies.

Each strategy draws the bytes of one damaged file from the bytes (or the parsed
content) of a valid one: flipped, truncated, inserted or deleted bytes, an empty
file, binary garbage, other text encodings (latin-1, UTF-16, UTF-32), numbers
replaced by NaN / inf / huge / negative values, lines dropped or repeated, and for
the structured formats wrong dtypes and shapes (``.npz``), images of other sizes,
depths and channel counts (PNG) and other YAML values. The fuzz tests and
``benchmarks/fuzz_readers.py`` share them.
"""
from __future__ import annotations

import io
import re
from typing import Dict, List, Optional, Tuple

import cv2
import numpy as np
import yaml
from hypothesis import strategies as st

#: Replacements for a number in a text file: non-finite, huge, negative, tiny,
#: spellings Python's ``int`` / ``float`` read (underscores, other digits) and junk.
NUMBERS = ("nan", "-nan", "NaN", "inf", "-inf", "INF", "Infinity", "1e308", "1e309",
           "-1e309", "-1e308", "1.7976931348623157e308", "1e-320", "4.9e-324",
           "9" * 25, "-" + "9" * 25, "9" * 5000, "18446744073709551616",
           "9223372036854775808", "-9223372036854775809", "-1", "-0", "0", "0.0", "1",
           "2", "-3.5", "1_000", "0x10", "1e", "..", "", "\u0663\u0661", "\u00b2",
           "1,5", "+", "--1", "1e5000", "2**64")
#: Text some formats treat specially.
JUNK_LINES = ("#", "# comment", ",", "\t", " ", "\x00", "\ufeff", "a b c", "1 2",
              "seq01_01 1 2 3", "0 ", "\u00b5s \u00e9t\u00e9", "---", "[", "{",
              "! tag", "& anchor", "* alias", "%YAML 1.1", "key: [unclosed",
              "\x1b[31m", "\r", "\u2028", "when: 2001-13-45", "n: !!float x")
_NUMBER = re.compile(rb"[-+]?(?:\d+\.?\d*(?:[eE][-+]?\d+)?|\.\d+(?:[eE][-+]?\d+)?|inf|nan)",
                     re.IGNORECASE)


# --------------------------------------------------------------------------- bytes
def _flip(data: bytes, draw) -> bytes:
    if not data:
        return data
    out = bytearray(data)
    for _ in range(draw(st.integers(1, 8))):
        i = draw(st.integers(0, len(out) - 1))
        out[i] ^= draw(st.integers(1, 255))
    return bytes(out)


def _truncate(data: bytes, draw) -> bytes:
    return data[: draw(st.integers(0, max(len(data) - 1, 0)))]


def _insert(data: bytes, draw) -> bytes:
    i = draw(st.integers(0, len(data)))
    return data[:i] + draw(st.binary(min_size=1, max_size=64)) + data[i:]


def _delete(data: bytes, draw) -> bytes:
    if not data:
        return data
    i = draw(st.integers(0, len(data) - 1))
    return data[:i] + data[i + draw(st.integers(1, 64)):]


def _duplicate(data: bytes, draw) -> bytes:
    if not data:
        return data
    i = draw(st.integers(0, len(data) - 1))
    j = draw(st.integers(i, min(len(data), i + 256)))
    return data[:j] + data[i:j] * draw(st.integers(1, 4)) + data[j:]


_BYTE_OPS = {"flip": _flip, "truncate": _truncate, "insert": _insert, "delete": _delete,
             "duplicate": _duplicate}


@st.composite
def byte_mutations(draw, data: bytes) -> bytes:
    """``data`` with one to three byte-level mutations, or an empty file, or binary
    garbage."""
    kind = draw(st.sampled_from(("mutate", "mutate", "mutate", "empty", "garbage")))
    if kind == "empty":
        return b""
    if kind == "garbage":
        return draw(st.binary(min_size=1, max_size=512))
    for _ in range(draw(st.integers(1, 3))):
        data = _BYTE_OPS[draw(st.sampled_from(sorted(_BYTE_OPS)))](data, draw)
    return data


# --------------------------------------------------------------------------- text
def _replace_number(text: bytes, draw) -> bytes:
    spans = [m.span() for m in _NUMBER.finditer(text)]
    if not spans:
        return text
    a, b = draw(st.sampled_from(spans))
    new = draw(st.one_of(st.sampled_from(NUMBERS),
                         st.floats(allow_nan=True, allow_infinity=True).map(repr),
                         st.integers(-2 ** 70, 2 ** 70).map(str)))
    return text[:a] + new.encode() + text[b:]


def _lines(text: bytes) -> List[bytes]:
    return text.split(b"\n")


def _line_op(text: bytes, draw) -> bytes:
    lines = _lines(text)
    i = draw(st.integers(0, len(lines) - 1))
    op = draw(st.sampled_from(("drop", "repeat", "swap", "junk", "join", "crlf")))
    if op == "drop":
        del lines[i]
    elif op == "repeat":
        lines.insert(i, lines[i])
    elif op == "swap":
        j = draw(st.integers(0, len(lines) - 1))
        lines[i], lines[j] = lines[j], lines[i]
    elif op == "junk":
        junk = draw(st.one_of(st.sampled_from(JUNK_LINES), st.text(max_size=40)))
        lines.insert(i, junk.encode("utf-8", "surrogatepass"))
    elif op == "join":
        return b" ".join(lines)
    else:
        return b"\r\n".join(lines)
    return b"\n".join(lines)


def _reencode(text: bytes, draw) -> bytes:
    s = text.decode("utf-8", "replace")
    if draw(st.booleans()):  # non-ASCII letters, so that latin-1 differs from UTF-8
        i = draw(st.integers(0, len(s)))
        s = s[:i] + draw(st.sampled_from(("\u00e9", "\u00b5", "\u00ff\u00fe", "\u00e4 "))) + s[i:]
    enc = draw(st.sampled_from(("latin-1", "utf-16", "utf-16-le", "utf-32", "cp1252",
                                "utf-8-sig", "utf-7")))
    return s.encode(enc, "replace")


_TEXT_OPS = {"number": _replace_number, "line": _line_op, "encoding": _reencode}


@st.composite
def text_mutations(draw, text: bytes) -> bytes:
    """A text file with one to three mutations: a number replaced (NaN, inf,
    huge, negative, junk), a line dropped / repeated / swapped / added, the lines
    joined or CRLF-ended, the text re-encoded; or any of :func:`byte_mutations`."""
    if draw(st.integers(0, 3)) == 0:
        return draw(byte_mutations(text))
    for _ in range(draw(st.integers(1, 3))):
        text = _TEXT_OPS[draw(st.sampled_from(sorted(_TEXT_OPS)))](text, draw)
    return text


# --------------------------------------------------------------------------- npz
_ODD_DTYPES = ("float16", "float64", "int8", "uint8", "uint64", "bool", "complex64",
               "S8", "U8", "datetime64[s]", "V8", "object", "f4,i4")
_SPECIAL = (np.nan, np.inf, -np.inf, 1e300, -1e300, 3.5e38, -1.0, -5e9, 0.0, 2.0 ** 63,
            2.0 ** 64, 1e-320)


def npz_bytes(arrays: Dict[str, np.ndarray], compressed: bool = False) -> bytes:
    """The ``.npz`` archive of ``arrays`` as ``np.savez`` writes it (object arrays
    are pickled, as ``np.savez`` does)."""
    buf = io.BytesIO()
    (np.savez_compressed if compressed else np.savez)(buf, **arrays)
    return buf.getvalue()


def _astype(a: np.ndarray, dtype: str, draw) -> np.ndarray:
    if dtype.startswith("S"):  # bytes, possibly not UTF-8
        return np.array([draw(st.binary(max_size=8)) for _ in range(a.size)],
                        dtype="S8").reshape(a.shape)
    if dtype == "object":
        return np.array(a.tolist() if a.size else [], dtype=object)
    if dtype == "f4,i4":
        return np.zeros(a.shape[:1], dtype=dtype)
    if dtype == "V8":
        return np.zeros(a.shape, dtype="V8")
    try:
        return a.astype(dtype)
    except (TypeError, ValueError):
        return np.zeros(a.shape, dtype=dtype)


@st.composite
def npz_cases(draw, arrays: Dict[str, np.ndarray]) -> Tuple[bytes, Optional[str]]:
    """``(file bytes, field)``: a detection archive with one field given a wrong
    dtype, shape, length or special values (NaN, inf, huge, negative), removed, or
    an unknown field added (``field`` names it); or the bytes of a valid archive
    mutated (``field`` None)."""
    arrays = {k: np.array(v) for k, v in arrays.items()}
    if draw(st.integers(0, 2)) == 0:
        data = npz_bytes(arrays, draw(st.booleans()))
        return draw(byte_mutations(data)), None
    field = draw(st.sampled_from(sorted(arrays) + ["unknown"]))
    if field == "unknown":
        arrays["extra"] = np.zeros(2)
        return npz_bytes(arrays), "extra"
    a = arrays[field]
    op = draw(st.sampled_from(("dtype", "shape", "length", "values", "remove", "scalar")))
    if op == "dtype":
        a = _astype(a, draw(st.sampled_from(_ODD_DTYPES)), draw)
    elif op == "shape":
        shape = tuple(draw(st.lists(st.integers(0, 6), min_size=0, max_size=3)))
        a = np.resize(a, shape) if a.size and np.prod(shape) else np.zeros(shape, a.dtype)
    elif op == "length":
        n = draw(st.integers(0, 6))
        a = np.resize(a, (n,) + a.shape[1:]) if a.size else np.zeros((n,) + a.shape[1:],
                                                                        a.dtype)
    elif op == "values" and a.size and a.dtype.kind in "iuf":
        a = a.astype(np.float64) if a.dtype.kind == "f" or draw(st.booleans()) else a.copy()
        flat = a.reshape(-1)
        for _ in range(draw(st.integers(1, 3))):
            v = draw(st.sampled_from(_SPECIAL))
            i = draw(st.integers(0, flat.size - 1))
            if a.dtype.kind == "f":
                flat[i] = v
            else:
                flat[i] = draw(st.sampled_from((np.iinfo(a.dtype).min, np.iinfo(a.dtype).max,
                                                -1, 0, 2 ** 31)))
    elif op == "values" and a.dtype.kind == "U":
        a = np.array([draw(st.text(max_size=6)) for _ in range(a.size)], dtype=str)
    elif op == "remove":
        del arrays[field]
        return npz_bytes(arrays), field
    elif op == "scalar":
        a = np.asarray(draw(st.sampled_from(_SPECIAL)))
    arrays[field] = a
    return npz_bytes(arrays, draw(st.booleans())), field


# --------------------------------------------------------------------------- images
def png_bytes(img: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", img)
    assert ok, "PNG encoding failed"
    return buf.tobytes()


@st.composite
def png_cases(draw, data: bytes) -> bytes:
    """A PNG with its bytes mutated, or a valid PNG of another size (1 to 40 pixels
    a side), bit depth (8 / 16) and channel count (1, 3, 4), or another format
    (JPEG, BMP) under the same name."""
    kind = draw(st.sampled_from(("mutate", "mutate", "image", "other format")))
    if kind == "mutate":
        return draw(byte_mutations(data))
    h, w = draw(st.integers(1, 40)), draw(st.integers(1, 40))
    c = draw(st.sampled_from((1, 3, 4)))
    dtype = draw(st.sampled_from((np.uint8, np.uint16)))
    seed = draw(st.integers(0, 2 ** 32 - 1))
    img = np.random.default_rng(seed).integers(0, np.iinfo(dtype).max, (h, w, c),
                                               dtype=dtype, endpoint=True)
    img = img[..., 0] if c == 1 else img
    if kind == "image":
        return png_bytes(img)
    ext = draw(st.sampled_from((".jpg", ".bmp", ".tiff")))
    ok, buf = cv2.imencode(ext, img.astype(np.uint8) if ext != ".tiff" else img)
    assert ok
    return buf.tobytes()


# --------------------------------------------------------------------------- YAML
_YAML_SCALARS = st.one_of(
    st.none(), st.booleans(), st.integers(-2 ** 70, 2 ** 70),
    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=12),
    st.sampled_from(NUMBERS))
YAML_VALUES = st.recursive(_YAML_SCALARS,
                           lambda inner: st.lists(inner, max_size=3)
                           | st.dictionaries(st.text(max_size=8), inner, max_size=3),
                           max_leaves=8)
#: YAML that a full loader would turn into code; ``{marker}`` is a file it would create.
UNSAFE_YAML = (
    "!!python/object/apply:os.system ['touch {marker}']\n",
    "epochs: !!python/object/apply:os.system ['touch {marker}']\n",
    "model: !!python/object/new:subprocess.Popen [['touch', '{marker}']]\n",
    "- !!python/object/apply:os.system ['touch {marker}']\n",
    "x: !!python/name:os.system\n",
    "x: !!python/module:os\n",
)
#: YAML that is hard on a loader: deep nesting, an alias of itself, aliases of
#: aliases that expand to 10^9 values.
HOSTILE_YAML = (
    "model: {kwargs: {a: " + "[" * 1000 + "]" * 1000 + "}}\n",
    "model:\n  kwargs: &a {x: *a}\n",
    "model:\n  kwargs: &a [*a]\n",
    "model:\n  kwargs:\n    a: &a [1, 1, 1, 1, 1, 1, 1, 1, 1, 1]\n"
    + "".join(f"    {c}: &{c} [{', '.join([f'*{p}'] * 10)}]\n"
              for p, c in zip("abcdefgh", "bcdefghi")),
)


def _dotted(data, prefix: str = "") -> List[str]:
    out = []
    if isinstance(data, dict):
        for k, v in data.items():
            out.append(f"{prefix}{k}")
            out += _dotted(v, f"{prefix}{k}.")
    return out


def _set_dotted(data, key: str, value) -> None:
    parts = key.split(".")
    for p in parts[:-1]:
        data = data[p]
    data[parts[-1]] = value


@st.composite
def yaml_cases(draw, text: str, marker: str) -> bytes:
    """A YAML file: ``text`` with its text or bytes mutated, one of its values (at
    any depth) or keys replaced by a random YAML value, a payload that would run
    ``touch marker`` under an unsafe loader, or one of :data:`HOSTILE_YAML`."""
    kind = draw(st.sampled_from(("text", "text", "value", "value", "key", "unsafe",
                                 "hostile")))
    if kind == "text":
        return draw(text_mutations(text.encode()))
    if kind == "unsafe":
        payload = draw(st.sampled_from(UNSAFE_YAML)).format(marker=marker)
        return (payload if draw(st.booleans()) else text + payload).encode()
    if kind == "hostile":
        return draw(st.sampled_from(HOSTILE_YAML)).encode()
    data = yaml.safe_load(text)
    keys = _dotted(data)
    if not keys:
        return yaml.safe_dump(draw(YAML_VALUES)).encode()
    key = draw(st.sampled_from(keys))
    if kind == "value":
        _set_dotted(data, key, draw(YAML_VALUES))
    else:
        parts = key.split(".")
        parent = data
        for p in parts[:-1]:
            parent = parent[p]
        parent[draw(st.one_of(_YAML_SCALARS.filter(lambda v: v == v), st.just(parts[-1])))] = \
            parent.pop(parts[-1])
    return yaml.safe_dump(data, allow_unicode=draw(st.booleans())).encode()


@st.composite
def override_cases(draw, keys: List[str], marker: str) -> str:
    """A ``--set KEY=VALUE`` string: a known dotted key (or a mangled one) and a
    random value (special numbers, YAML, unsafe YAML tags, text)."""
    key = draw(st.one_of(st.sampled_from(keys), st.sampled_from(keys).map(lambda k: k + ".x"),
                         st.text(max_size=10)))
    value = draw(st.one_of(
        st.sampled_from(NUMBERS), st.sampled_from(JUNK_LINES), st.text(max_size=20),
        YAML_VALUES.map(lambda v: yaml.safe_dump(v, default_flow_style=True,
                                                 width=float("inf")).strip()),
        st.just("[" * 1000), st.just("&a [*a]"),
        st.sampled_from(UNSAFE_YAML).map(lambda p: p.format(marker=marker).strip())))
    sep = draw(st.sampled_from(("=", "=", " = ", "", "==")))
    # one command-line argument: messages quote it, so it holds no line break
    return f"{key}{sep}{value}".replace("\n", " ")


# --------------------------------------------------------------------------- checkpoints
class RunsCode:
    """Unpickling this creates ``marker``: the stand-in for code a crafted file runs."""

    def __init__(self, marker: str):
        self.marker = marker

    def __reduce__(self):
        return open, (self.marker, "w")


def checkpoint_bytes(payload: bytes, version=2, size=None, digest=None) -> bytes:
    """A checkpoint container around ``payload`` (a valid header unless told)."""
    import hashlib
    import json

    header = json.dumps({"version": version, "size": len(payload) if size is None else size,
                         "sha256": hashlib.sha256(payload).hexdigest() if digest is None
                         else digest})
    return b"org_pyg-checkpoint " + header.encode() + b"\n" + payload


def torch_bytes(obj) -> bytes:
    import torch

    buf = io.BytesIO()
    torch.save(obj, buf)
    return buf.getvalue()


def _objects(marker: str, refused: bool = True):
    """Values a payload may hold: plain ones, and (``refused``) ones the safe loader
    refuses."""
    import torch

    plain = st.one_of(st.none(), st.booleans(), st.integers(-2 ** 70, 2 ** 70),
                      st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=8),
                      st.integers(0, 4).map(lambda n: torch.full((n,), float("nan"))),
                      st.sampled_from((torch.float16, torch.int8, torch.bool)).map(
                          lambda d: torch.zeros(2, 3, dtype=d)))
    unsafe = st.one_of(st.just(RunsCode(marker)), st.just(np.zeros(3)),
                        st.just({1, 2}), st.just(complex(1, 2)), st.just(np.float64(1.5)),
                        st.just(Exception("x")), st.just(range(3)),
                        st.binary(max_size=8))  # bytes pickle through _codecs.encode
    leaf = st.one_of(plain, plain, unsafe) if refused else plain
    return st.recursive(leaf, lambda inner: st.one_of(
        st.lists(inner, max_size=3), st.tuples(inner, inner),
        st.dictionaries(st.one_of(st.text(max_size=6), st.integers()), inner, max_size=3)),
        max_leaves=8)


@st.composite
def checkpoint_cases(draw, good: bytes, marker: str) -> bytes:
    """A damaged or crafted checkpoint file: byte mutations of the whole file or of
    its header line; a header with other values; a payload mutated behind a header
    that matches it (so it reaches the unpickler); or a payload of other objects,
    some of which would run code."""
    end = good.index(b"\n")
    header, payload = good[:end], good[end + 1:]
    kind = draw(st.sampled_from(("bytes", "header", "fields", "payload", "objects",
                                 "objects")))
    if kind == "bytes":
        return draw(byte_mutations(good))
    if kind == "header":
        return draw(text_mutations(header)) + b"\n" + payload
    if kind == "fields":
        odd = st.one_of(st.none(), st.integers(-2 ** 65, 2 ** 65), st.text(max_size=5),
                        st.floats(allow_nan=True), st.lists(st.integers(), max_size=2))
        return checkpoint_bytes(payload, version=draw(st.one_of(st.just(2), st.just(1), odd)),
                                size=draw(st.one_of(st.none(), odd)),
                                digest=draw(st.one_of(st.none(), odd)))
    if kind == "payload":
        return checkpoint_bytes(draw(byte_mutations(payload)))
    return checkpoint_bytes(torch_bytes(draw(_objects(marker))),
                            version=draw(st.sampled_from((1, 2))))


@st.composite
def training_state_cases(draw, state: dict, marker: str) -> Tuple[bytes, Optional[str]]:
    """A well-formed checkpoint whose training state is wrong: an entry dropped,
    replaced by another value, or a tensor of another shape or dtype; the field
    changed is returned, which the error must name."""
    import copy

    import torch

    state = copy.deepcopy(state)
    key = draw(st.sampled_from(sorted(state)))
    op = draw(st.sampled_from(("drop", "replace", "tensor")))
    if op == "drop":
        del state[key]
    elif op == "replace":
        state[key] = draw(_objects(marker, refused=False))  # refusals: checkpoint_cases
    else:
        weights = state["model"]
        name = draw(st.sampled_from(sorted(weights)))
        shape = draw(st.lists(st.integers(0, 4), max_size=3))
        weights[name] = torch.zeros(shape, dtype=draw(st.sampled_from(
            (torch.float32, torch.float64, torch.int64, torch.bool))))
        key = "model"
    return checkpoint_bytes(torch_bytes(state)), key
