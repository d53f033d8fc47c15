"""The store's `.npy` files on the way in: the header parsed without numpy's `ast`, and every
file checked against what the manifest promises (dtype, shape, size, finite values), so
that a broken file is a DatasetError naming it."""

from __future__ import annotations

import math
import re
import struct
from dataclasses import dataclass

import numpy as np

from ..errors import DatasetError


@dataclass
class _Spec:
    rel: str  # path inside the dataset folder
    dtype: np.dtype
    shape: tuple  # ints, or None for "any"
    finite: bool = True
    mmap: bool = False


# The .npy header is read here and not by numpy: numpy parses it with ast.literal_eval, and
# CPython 3.11's AST builder keeps its recursion counter per interpreter, not per thread, so
# two request threads parsing at once (a GC finaliser switching threads mid-parse) fail with
# "SystemError: AST constructor recursion depth mismatch". The header is a fixed-format dict
# literal; a strict parser of it needs no ast and no lock.

_NPY_MAGIC = b"\x93NUMPY"
_NPY_HEADER_MAX = 65536  # bytes; numpy writes < 200 for any array we store
_NPY_LENGTH = {1: ("<H", "latin1"), 2: ("<I", "latin1"), 3: ("<I", "utf8")}
_NPY_ENTRY = re.compile(r"""\s*(?P<q>['"])(?P<key>\w+)(?P=q)\s*:\s*(?:
      (?P<sq>['"])(?P<descr>[^'"\\]*)(?P=sq)      # 'descr': '<f8'
    | (?P<bool>True|False)                        # 'fortran_order': False
    | \((?P<shape>[^()]*)\)                        # 'shape': (5, 6)
    )\s*(?P<comma>,?)""", re.VERBOSE)
_NPY_INT = re.compile(r"\s*(\d+)\s*")


@dataclass(frozen=True)
class NpyHeader:
    shape: tuple[int, ...]
    fortran_order: bool
    dtype: np.dtype
    data_offset: int  # bytes before the data

    @property
    def count(self) -> int:
        return math.prod(self.shape)  # Python ints: a forged shape cannot overflow


def _bad_npy(path: str, why: str) -> DatasetError:
    return DatasetError(f"{path}: not a valid .npy file ({why})")


def parse_npy_header(path: str, raw: bytes) -> NpyHeader:
    """The header of a .npy file from its first bytes (at least the whole header).
    Accepts what numpy's format versions 1-3 allow for a dtype given as a string."""
    if len(raw) < 8 and _NPY_MAGIC.startswith(raw[:6]):
        raise _bad_npy(path, f"{len(raw)} bytes, shorter than any .npy header")
    if raw[:6] != _NPY_MAGIC:
        raise _bad_npy(path, "no .npy magic string at the start")
    major, minor = raw[6], raw[7]
    if major not in _NPY_LENGTH or minor != 0:
        raise _bad_npy(path, f"format version {major}.{minor}; known: 1.0, 2.0, 3.0")
    fmt, encoding = _NPY_LENGTH[major]
    start = 8 + struct.calcsize(fmt)
    if len(raw) < start:
        raise _bad_npy(path, "truncated in the header length")
    (length,) = struct.unpack(fmt, raw[8:start])
    if length > _NPY_HEADER_MAX:
        raise _bad_npy(path, f"header of {length} bytes, more than {_NPY_HEADER_MAX}")
    if len(raw) < start + length:
        raise _bad_npy(path, f"truncated in the header ({len(raw) - start} of {length} bytes)")
    try:
        text = raw[start:start + length].decode(encoding)
    except UnicodeDecodeError as e:
        raise _bad_npy(path, f"header is not {encoding}: {e}") from None
    body = text.rstrip(" \n\r\t\x00")
    if not (body.lstrip().startswith("{") and body.endswith("}")):
        raise _bad_npy(path, f"header is not a dict literal: {text.strip()[:80]!r}")
    body = body.lstrip()[1:-1]
    found: dict[str, object] = {}
    pos, comma = 0, True
    while body[pos:].strip():
        m = _NPY_ENTRY.match(body, pos)
        if m is None or not comma:
            raise _bad_npy(path, f"cannot parse the header at {body[pos:].strip()[:40]!r}")
        key = m["key"]
        if key in found:
            raise _bad_npy(path, f"header has {key!r} twice")
        found[key] = m
        pos, comma = m.end(), bool(m["comma"])
    if set(found) != {"descr", "fortran_order", "shape"}:
        raise _bad_npy(path, f"header keys {sorted(found)}, expected ['descr', 'fortran_order', 'shape']")
    d, fo, sh = found["descr"], found["fortran_order"], found["shape"]
    if d["descr"] is None:
        raise _bad_npy(path, "'descr' is not a dtype string (structured dtypes are not stored)")
    if fo["bool"] is None:
        raise _bad_npy(path, "'fortran_order' is not True or False")
    if sh["shape"] is None:
        raise _bad_npy(path, "'shape' is not a tuple")
    items = sh["shape"].split(",")
    if items[-1].strip() == "":
        items = items[:-1]  # "(5,)" and "()"
    elif len(items) == 1:
        raise _bad_npy(path, f"'shape' ({sh['shape']}) is not a tuple (one dimension needs a trailing comma)")
    dims = [_NPY_INT.fullmatch(x) for x in items]
    if not all(dims):
        raise _bad_npy(path, f"'shape' ({sh['shape']}) is not a tuple of non-negative integers")
    try:
        dtype = np.dtype(d["descr"])
    except TypeError as e:
        raise _bad_npy(path, f"'descr' {d['descr']!r} is not a dtype ({e})") from None
    return NpyHeader(tuple(int(x[1]) for x in dims), fo["bool"] == "True", dtype, start + length)


def _shaped(a: np.ndarray, h: NpyHeader, path: str) -> np.ndarray:
    if a.size != h.count:
        raise DatasetError(f"{path}: truncated ({a.size} of {h.count} values)")
    return a.reshape(h.shape, order="F" if h.fortran_order else "C")


def _read_header(fs, path: str) -> NpyHeader:
    """The header of a .npy file, without reading its data."""
    try:
        with fs.open(path, "rb") as f:
            raw = f.read(12)
            fmt = _NPY_LENGTH.get(raw[6]) if len(raw) == 12 and raw[:6] == _NPY_MAGIC else None
            if fmt is not None:  # else parse_npy_header says what is wrong with the start
                start = 8 + struct.calcsize(fmt[0])
                length = struct.unpack(fmt[0], raw[8:start])[0]
                raw += f.read(max(0, start + min(length, _NPY_HEADER_MAX) - len(raw)))
    except FileNotFoundError:
        raise DatasetError(f"{path}: missing file") from None
    except OSError as e:
        raise DatasetError(f"{path}: cannot read ({e})") from None
    return parse_npy_header(path, raw)


def _load_checked(fs, path: str, spec: _Spec, mmap: bool) -> np.ndarray:
    h = _read_header(fs, path)
    shape, dtype, data_offset = h.shape, h.dtype, h.data_offset
    if dtype != spec.dtype:
        raise DatasetError(f"{path}: dtype {dtype}, expected {spec.dtype}")
    if dtype.hasobject:
        raise DatasetError(f"{path}: dtype {dtype} holds Python objects; pickled arrays are never loaded")
    expected = tuple(shape if s is None else s for s, shape in zip(spec.shape, shape)) \
        if len(shape) == len(spec.shape) else spec.shape
    if tuple(shape) != tuple(expected):
        want = ", ".join("*" if s is None else str(s) for s in spec.shape) + ("," if len(spec.shape) == 1 else "")
        raise DatasetError(f"{path}: shape {tuple(shape)}, expected ({want})")
    need = data_offset + h.count * dtype.itemsize
    if fs.size(path) < need:
        raise DatasetError(f"{path}: truncated ({fs.size(path)} bytes, header promises {need})")
    try:
        a = fs.load_npy(path, h, mmap and spec.mmap and h.count > 0 and len(shape) > 0)
    except (ValueError, OSError, EOFError) as e:
        raise DatasetError(f"{path}: cannot read ({e})") from None
    if spec.finite and a.dtype.kind == "f":
        _check_finite(a, path)
    return a


def _check_finite(a: np.ndarray, path: str, chunk: int = 1 << 20) -> None:
    # chunked so that a memory-mapped cloud of millions of points is never copied whole
    if a.ndim == 0:
        if not np.isfinite(a):
            raise DatasetError(f"{path}: non-finite value")
        return
    for start in range(0, len(a), chunk):
        block = np.asarray(a[start: start + chunk])
        ok = np.isfinite(block)
        if not ok.all():
            row = start + int(np.flatnonzero(~ok.reshape(len(block), -1).all(axis=1))[0])
            raise DatasetError(f"{path}: non-finite value (first at row {row})")

