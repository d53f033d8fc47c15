"""The file systems under a store: plain os for local folders (fast, fsync, mmap), fsspec
for anything else. Both offer the same small set of operations, so the writer and the
Store never ask which one they have."""

from __future__ import annotations

import os
import shutil

import numpy as np

from .arrays import NpyHeader, _shaped


class _LocalFS:
    local = True

    def __init__(self, durable: bool = True):
        self.durable = durable  # fsync files and folders before the rename (off: tests, scratch stores)

    def join(self, *parts: str) -> str:
        return os.path.join(*parts)

    def parent(self, p: str) -> str:
        return os.path.dirname(p.rstrip("/")) or "."

    def basename(self, p: str) -> str:
        return os.path.basename(p.rstrip("/"))

    def exists(self, p: str) -> bool:
        return os.path.exists(p)

    def isdir(self, p: str) -> bool:
        return os.path.isdir(p)

    def isfile(self, p: str) -> bool:
        return os.path.isfile(p)

    def listdir(self, p: str) -> list[str]:
        return sorted(os.listdir(p)) if os.path.isdir(p) else []

    def makedirs(self, p: str) -> None:
        os.makedirs(p, exist_ok=True)

    def open(self, p: str, mode: str):
        return open(p, mode)

    def size(self, p: str) -> int:
        return os.path.getsize(p)

    def sync_file(self, f) -> None:
        f.flush()
        if self.durable:
            os.fsync(f.fileno())

    def sync_dir(self, p: str) -> None:
        if not self.durable:
            return
        fd = os.open(p, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)

    def rename(self, src: str, dst: str) -> None:
        os.rename(src, dst)  # atomic on POSIX; fails if dst is a non-empty folder

    def replace_file(self, src: str, dst: str) -> None:
        os.replace(src, dst)  # atomic on POSIX

    def exchange(self, a: str, b: str) -> bool:
        """Swap two folders in one atomic step (Linux renameat2 RENAME_EXCHANGE), so that
        an overwrite never has a moment without the dataset. False where unsupported."""
        return _rename_exchange(a, b)

    def rmtree(self, p: str) -> None:
        shutil.rmtree(p, ignore_errors=True)

    def load_npy(self, p: str, h: NpyHeader, mmap: bool):
        order = "F" if h.fortran_order else "C"
        if mmap:
            return np.memmap(p, dtype=h.dtype, mode="r", offset=h.data_offset, shape=h.shape, order=order)
        with open(p, "rb") as f:
            f.seek(h.data_offset)
            a = np.fromfile(f, dtype=h.dtype, count=h.count)
        return _shaped(a, h, p)


def _rename_exchange(a: str, b: str) -> bool:
    import ctypes
    import errno
    import sys

    if not sys.platform.startswith("linux"):
        return False
    try:
        renameat2 = ctypes.CDLL(None, use_errno=True).renameat2
    except (OSError, AttributeError):  # glibc < 2.28
        return False
    at_fdcwd, rename_exchange = -100, 2
    if renameat2(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.ENOSYS, errno.EINVAL, errno.EOPNOTSUPP, errno.EXDEV):
        return False  # kernel or file system without it: the caller falls back to two renames
    raise OSError(err, os.strerror(err), a)


class _FsspecFS:
    local = False

    def __init__(self, fs):
        self.fs = fs

    def join(self, *parts: str) -> str:
        return "/".join([parts[0].rstrip("/")] + [q.strip("/") for q in parts[1:]])

    def parent(self, p: str) -> str:
        return p.rstrip("/").rsplit("/", 1)[0]

    def basename(self, p: str) -> str:
        return p.rstrip("/").rsplit("/", 1)[-1]

    def exists(self, p: str) -> bool:
        return self.fs.exists(p)

    def isdir(self, p: str) -> bool:
        return self.fs.isdir(p)

    def isfile(self, p: str) -> bool:
        return self.fs.isfile(p)

    def listdir(self, p: str) -> list[str]:
        if not self.fs.isdir(p):
            return []
        return sorted(self.basename(e) for e in self.fs.ls(p, detail=False))

    def makedirs(self, p: str) -> None:
        self.fs.makedirs(p, exist_ok=True)

    def open(self, p: str, mode: str):
        return self.fs.open(p, mode)

    def size(self, p: str) -> int:
        return int(self.fs.size(p))

    def sync_file(self, f) -> None:
        f.flush()

    def sync_dir(self, p: str) -> None:
        pass

    def rename(self, src: str, dst: str) -> None:
        if self.fs.exists(dst):
            raise FileExistsError(dst)
        self.fs.mv(src, dst, recursive=True)

    def replace_file(self, src: str, dst: str) -> None:
        self.fs.mv(src, dst)  # object stores replace a key in one put

    def exchange(self, a: str, b: str) -> bool:
        return False

    def rmtree(self, p: str) -> None:
        if self.fs.exists(p):
            self.fs.rm(p, recursive=True)

    def load_npy(self, p: str, h: NpyHeader, mmap: bool):
        with self.fs.open(p, "rb") as f:
            f.seek(h.data_offset)
            data = f.read(h.count * h.dtype.itemsize)
        return _shaped(np.frombuffer(data, dtype=h.dtype).copy(), h, p)


def _durable_default() -> bool:
    return os.environ.get("REFPATH_STORE_FSYNC", "1").strip().lower() not in ("0", "false", "no", "off")


def _filesystem(root, durable: bool | None = None) -> tuple[object, str]:
    """(fs, root path) for a folder path, a `file://` URL or any fsspec URL."""
    s = os.fspath(root)
    durable = _durable_default() if durable is None else durable
    if "://" not in s:
        return _LocalFS(durable), os.path.abspath(s)
    import fsspec
    from fsspec.implementations.local import LocalFileSystem

    fs, path = fsspec.core.url_to_fs(s)
    if isinstance(fs, LocalFileSystem):
        return _LocalFS(durable), os.path.abspath(path)
    return _FsspecFS(fs), path.rstrip("/") or "/"

