"""The store reads .npy headers itself: the same answer as numpy for every array it can
hold, a clear error naming the file for a broken header, no `ast` on the read path, and
no failure when many threads read at once (CPython 3.11's AST builder is not safe there)."""

from __future__ import annotations

import ast
import gc
import sys
import threading
import time

import numpy as np
import pytest

from backend.errors import DatasetError
from backend.store import Store, _load_checked, _LocalFS, _read_header, _Spec, parse_npy_header

ARRAYS = {
    "f8_2d": np.arange(30.0).reshape(5, 6), "i8_1d": np.arange(3, dtype=np.int64),
    "empty": np.zeros((0, 3), np.float32), "scalar": np.array(3.5), "fortran": np.asfortranarray(np.arange(12.0).reshape(3, 4)),
    "u1_3d": np.arange(24, dtype=np.uint8).reshape(2, 3, 4), "bool": np.array([True, False, True]),
    "complex": np.arange(4) * (1 + 2j), "big_endian": np.arange(3, dtype=">f8"), "one": np.array([7], np.int8),
}


def _numpy_header(path):
    from numpy.lib import _format_impl as fmt

    with open(path, "rb") as f:
        version = fmt.read_magic(f)
        shape, fortran, dtype = fmt._read_array_header(f, version)
        return shape, fortran, dtype, f.tell()


@pytest.mark.parametrize("version", [(1, 0), (2, 0), (3, 0)])
@pytest.mark.parametrize("name", sorted(ARRAYS))
def test_header_and_data_as_numpy_reads_them(tmp_path, name, version):
    a = ARRAYS[name]
    p = tmp_path / f"{name}.npy"
    with open(p, "wb") as f:
        np.lib.format.write_array(f, a, version=version)
    h = _read_header(_LocalFS(False), str(p))
    assert (h.shape, h.fortran_order, h.dtype, h.data_offset) == _numpy_header(p)
    for mmap in (False, True):
        b = _load_checked(_LocalFS(False), str(p), _Spec(p.name, h.dtype, h.shape, finite=False, mmap=True), mmap)
        assert b.dtype == a.dtype and b.shape == a.shape and np.array_equal(b, a)


def _raw(header: str, version: int = 1) -> bytes:
    body = header.encode("latin1")
    return b"\x93NUMPY" + bytes([version, 0]) + (len(body).to_bytes(2, "little") if version == 1
                                                   else len(body).to_bytes(4, "little")) + body


@pytest.mark.parametrize("raw, why", [
    (b"", "0 bytes, shorter than any .npy header"),
    (b"PK\x03\x04 not an npy", "no .npy magic"),
    (b"\x93NUMPY\x04\x00\x10\x00" + b" " * 16, "format version 4.0"),
    (b"\x93NUMPY\x01\x00\x50\x00{'descr'", r"truncated in the header \(8 of 80 bytes\)"),
    (_raw("{'descr': '<f8', 'fortran_order': False}\n"), r"header keys \['descr', 'fortran_order'\]"),
    (_raw("{'descr': '<f8', 'fortran_order': False, 'shape': (5), }\n"), "trailing comma"),
    (_raw("{'descr': '<f8', 'fortran_order': False, 'shape': (5, -1), }\n"), "non-negative integers"),
    (_raw("{'descr': '<f8', 'fortran_order': 0, 'shape': (5,), }\n"), "cannot parse the header at \"'fortran_order'"),
    (_raw("{'descr': '<f8' 'fortran_order': False, 'shape': (5,), }\n"), "cannot parse the header at"),
    (_raw("{'descr': '<f8', 'descr': '<f8', 'fortran_order': False, 'shape': (5,), }\n"), "'descr' twice"),
    (_raw("{'descr': '<zz', 'fortran_order': False, 'shape': (5,), }\n"), "'descr' '<zz' is not a dtype"),
    (_raw("{'descr': [('a', '<f8')], 'fortran_order': False, 'shape': (5,), }\n"), "cannot parse the header"),
    (_raw("{'descr': '<f8', 'fortran_order': False, 'shape': (5,), '__import__': 1}\n"), "cannot parse"),
    (_raw("[1, 2, 3]\n"), "not a dict literal"),
])
def test_broken_header_is_an_error_naming_the_file(raw, why):
    with pytest.raises(DatasetError, match=r"^x/poses\.npy: not a valid \.npy file \(.*" + why):
        parse_npy_header("x/poses.npy", raw)


def _store_with_artifact(tmp_path):
    from backend.algorithms.trajectory import Trajectory
    from backend.dataset import Dataset, Manifest

    store = Store(tmp_path / "datasets", durable=False)
    n = 20
    t = np.arange(n, dtype=float)
    poses = np.zeros((n, 6))
    poses[:, 0] = t
    store.write_dataset(Dataset(manifest=Manifest(name="d", n_scans=n, sensors=["odometry"]), scan_timestamps=t,
                                odometry=Trajectory(t, poses, name="odometry")))
    rng = np.random.default_rng(0)
    arrays = {f"a{i}": rng.normal(size=(n, i % 4 + 1)) for i in range(30)}  # many headers per read
    store.write_artifact("d", "mcl", "run-1", arrays)
    return store, arrays


def test_a_broken_header_in_the_store_names_its_file(tmp_path):
    store, _ = _store_with_artifact(tmp_path)
    p = tmp_path / "datasets" / "d" / "odometry" / "poses.npy"
    raw = bytearray(p.read_bytes())
    raw[raw.index(b"'shape'"): raw.index(b"'shape'") + 7] = b"'shope'"
    p.write_bytes(bytes(raw))
    with pytest.raises(DatasetError, match=r"d/odometry/poses\.npy: not a valid \.npy file \(header keys"):
        store.read_dataset("d")


def test_reading_needs_no_ast(tmp_path, monkeypatch):
    """The root cause, checked directly: nothing on the store's read path parses Python."""
    store, arrays = _store_with_artifact(tmp_path)
    used = []

    def refuse(*a, **k):
        used.append(a[:1])
        raise RuntimeError("ast used while reading the store")

    with monkeypatch.context() as m:  # undone before pytest (which uses ast) reports
        m.setattr(ast, "literal_eval", refuse)
        m.setattr(ast, "parse", refuse)
        try:
            for mmap in (True, False):
                got, _ = store.read_artifact("d", "mcl", "run-1", mmap=mmap)
                same = all(np.array_equal(got[k], arrays[k]) for k in arrays)
                n = len(store.read_dataset("d", mmap=mmap).odometry)
            described = store.describe("d")["arrays"]["odometry/poses"]
        except RuntimeError:
            pass
    assert not used, f"ast called with {used[0]!r}"
    assert same and n == 20
    assert described == {"shape": [20, 6], "dtype": "float64"}


class _Finaliser:
    def __del__(self):
        sum(range(20))  # Python code that the collector runs: a point where threads switch


def test_many_threads_read_at_once(tmp_path):
    """Sixteen threads reading headers while the collector runs finalisers, as the request
    pool does under load. With numpy's header parse (ast.literal_eval) this failed with
    "SystemError: AST constructor recursion depth mismatch" on CPython 3.11.7."""
    import os

    store, arrays = _store_with_artifact(tmp_path)
    folder = store.artifact_path("d", "mcl", "run-1")
    files = [os.path.join(folder, f"{k}.npy") for k in arrays]
    errors: list[BaseException] = []
    reads = [0]
    stop = time.monotonic() + 6.0
    old_interval, old_threshold = sys.getswitchinterval(), gc.get_threshold()
    sys.setswitchinterval(1e-5)
    gc.set_threshold(50, 1, 1)

    def work():
        while time.monotonic() < stop:
            try:
                for p in files:
                    f = _Finaliser()
                    f.cycle = f  # garbage only the cyclic collector frees, running __del__
                    del f
                    _read_header(store.fs, p)
                reads[0] += len(files)
            except BaseException as e:  # noqa: BLE001 - every failure counts
                errors.append(e)

    try:
        pool = [threading.Thread(target=work) for _ in range(16)]
        for th in pool:
            th.start()
        for th in pool:
            th.join()
    finally:
        sys.setswitchinterval(old_interval)
        gc.set_threshold(*old_threshold)
    assert reads[0] > 1000
    assert not errors, f"{len(errors)} failures in {reads[0]} reads, first: {errors[0]!r}"
