"""Atomic folder writes: every file goes to a hidden temporary sibling folder, is fsynced,
and the folder is then renamed into place, so a reader never sees half a dataset and a
failed write leaves nothing."""

from __future__ import annotations

import errno
import json
import os
import re
import socket
import uuid
from contextlib import contextmanager

import numpy as np

from ..errors import DatasetError
from ..json_values import json_default
from .fs import _durable_default, _LocalFS

# Hidden names of a write in progress (a temporary folder) and of a version on its way out.
_TMP_PREFIX = ".tmp-"
_OLD_PREFIX = ".old-"

# Temporary folders carry their writer (pid and host), so the leftovers of a writer that
# died (a killed worker) can be swept while other writers are busy.
_WRITER_RE = re.compile(r"-w(\d+)@([^/@]+)$")


def _writer_tag() -> str:
    return f"-w{os.getpid()}@{socket.gethostname()}"


def _writer_dead(name: str) -> bool:
    """True only for a temporary folder of a process of this host that no longer runs."""
    m = _WRITER_RE.search(name)
    if m is None or m.group(2) != socket.gethostname():
        return False
    try:
        os.kill(int(m.group(1)), 0)
    except ProcessLookupError:
        return True
    except OSError:  # e.g. EPERM: it exists
        return False
    return False


class _FolderWriter:
    """Collects files in a temporary folder; `commit()` renames it into place."""

    def __init__(self, fs, target: str):
        self.fs = fs
        self.target = target
        parent = fs.parent(target)
        fs.makedirs(parent)
        self.tmp = fs.join(parent, f"{_TMP_PREFIX}{fs.basename(target)}-{uuid.uuid4().hex[:12]}{_writer_tag()}")
        fs.makedirs(self.tmp)
        self._dirs = {self.tmp}

    def _path(self, rel: str) -> str:
        p = self.fs.join(self.tmp, *rel.split("/"))
        d = self.fs.parent(p)
        if d not in self._dirs:
            self.fs.makedirs(d)
            self._dirs.add(d)
        return p

    def array(self, rel: str, a: np.ndarray) -> None:
        with self.fs.open(self._path(rel), "wb") as f:
            np.save(f, np.asarray(a), allow_pickle=False)
            self.fs.sync_file(f)

    def json(self, rel: str, obj, what: str) -> None:
        try:
            text = json.dumps(obj, indent=2, default=json_default, allow_nan=False)
        except (TypeError, ValueError) as e:
            raise DatasetError(f"{what}: not JSON serialisable: {e}") from None
        with self.fs.open(self._path(rel), "wb") as f:
            f.write((text + "\n").encode())
            self.fs.sync_file(f)

    def commit(self, overwrite: bool) -> str:
        fs = self.fs
        if fs.local:
            for d in sorted(self._dirs, key=len, reverse=True):
                fs.sync_dir(d)
        old = None
        if fs.exists(self.target):
            if not overwrite:
                raise DatasetError(f"{self.target}: already exists (use overwrite)")
            if fs.exchange(self.tmp, self.target):
                # the new version is in place; the old one now sits in the temp folder
                if fs.local:
                    fs.sync_dir(fs.parent(self.target))
                fs.rmtree(self.tmp)
                return self.target
            old = fs.join(fs.parent(self.target),
                          f"{_OLD_PREFIX}{fs.basename(self.target)}-{uuid.uuid4().hex[:12]}{_writer_tag()}")
            fs.rename(self.target, old)
        try:
            fs.rename(self.tmp, self.target)
        except BaseException as e:
            if old is not None:
                fs.rename(old, self.target)  # put the previous version back
            elif isinstance(e, OSError) and fs.exists(self.target):
                raise DatasetError(f"{self.target}: already exists (written by someone else meanwhile)") from None
            raise
        if fs.local:
            fs.sync_dir(fs.parent(self.target))
        if old is not None:
            fs.rmtree(old)
        return self.target

    def abort(self) -> None:
        self.fs.rmtree(self.tmp)


def _atomic_folder(fs, target: str, fill, overwrite: bool) -> str:
    w = None
    try:
        w = _FolderWriter(fs, target)
        fill(w)
        return w.commit(overwrite)
    except OSError as e:
        if _disk_full(e):
            # Name the disk, not the numpy internals: the user has to free space there.
            why = e.strerror if e.errno else str(e)
            raise DatasetError(f"{target}: not written, the disk is full ({why};{_free_space(fs, target)}); "
                               "nothing of it was kept") from None
        raise
    finally:
        if w is not None:
            w.abort()  # no-op after a successful commit (the temp folder is gone)


_NUMPY_SHORT_WRITE = re.compile(r"not enough free space|\d+ requested and \d+ written", re.IGNORECASE)


def _disk_full(e: OSError) -> bool:
    # numpy reports ENOSPC as a bare OSError, without errno: "Not enough free space to
    # write N bytes ..." (its preallocation) or "N requested and M written" (a short write).
    return e.errno in (errno.ENOSPC, errno.EDQUOT) or bool(_NUMPY_SHORT_WRITE.search(str(e)))


def _free_space(fs, target: str) -> str:
    if not fs.local:
        return ""
    p = fs.parent(target)
    while p and not os.path.isdir(p):
        p = os.path.dirname(p)
    try:
        st = os.statvfs(p)
    except OSError:
        return ""
    free_mb, size_mb = st.f_bavail * st.f_frsize / 1e6, st.f_blocks * st.f_frsize / 1e6
    return f" {free_mb:.1f} MB free of {size_mb:.1f} MB on the file system of {p}"


@contextmanager
def atomic_output_dir(path, overwrite: bool = False):
    """Yield a temporary sibling folder; on success it replaces `path` in one rename, on any
    error it is removed, so an export folder appears complete or not at all."""
    fs, target = _LocalFS(_durable_default()), os.path.abspath(os.fspath(path))
    if fs.exists(target) and not overwrite:
        raise DatasetError(f"{target}: already exists (use overwrite)")
    w = _FolderWriter(fs, target)
    try:
        yield w.tmp
        if fs.exists(target) and not fs.isdir(target):
            raise DatasetError(f"{target}: exists and is not a folder")
        w.commit(overwrite=True)
    finally:
        w.abort()
