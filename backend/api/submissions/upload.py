"""An uploaded trajectory file -> Trajectory, through the format readers.

Readers take paths, so the bytes go to a private temporary folder first; a zip (of
3DTK .pose/.frames files) is unpacked there, flat, after every member has been checked
(paths, links, nested archives, duplicates, declared sizes) and with the inflated bytes
counted. Error messages name the uploaded file, not the temporary path.
"""

from __future__ import annotations

import re
import stat
import tempfile
import zipfile
import zlib
from pathlib import Path, PurePosixPath

from ...algorithms.trajectory import Trajectory
from ...errors import FormatError

UPLOAD_FORMATS = ("tum", "kitti", "csv", "frames", "pose")
MAX_ZIP_MEMBERS = 100_000
_CHUNK = 1 << 20


def _check_members(zf: zipfile.ZipFile, limit_bytes: int) -> list[zipfile.ZipInfo]:
    """The members to unpack, all checked before any byte is written: no paths out of
    the archive, no links, no nested archives, no two files of the same (flattened) name,
    and their declared sizes within `limit_bytes` in sum."""
    members = zf.infolist()
    if len(members) > MAX_ZIP_MEMBERS:
        raise ValueError(f"zip holds {len(members)} files; at most {MAX_ZIP_MEMBERS}")
    files, seen, declared = [], {}, 0
    for m in members:
        # zip tools on Windows write backslashes; they separate folders all the same
        name = PurePosixPath(m.filename.replace("\\", "/"))
        if name.is_absolute() or ".." in name.parts or (name.parts and ":" in name.parts[0]):
            raise ValueError(f"zip member {m.filename!r} points outside the archive")
        if m.is_dir():
            continue
        if stat.S_ISLNK(m.external_attr >> 16):
            raise ValueError(f"zip member {m.filename!r} is a symbolic link; send the file itself")
        if name.suffix.lower() in (".zip", ".gz", ".bz2", ".xz", ".7z", ".tar", ".rar"):
            raise ValueError(f"zip member {m.filename!r} is an archive itself; send one flat zip")
        if m.flag_bits & 0x1:
            raise ValueError(f"zip member {m.filename!r} is encrypted")
        if name.name in seen:
            raise ValueError(f"zip members {seen[name.name]!r} and {m.filename!r} have the same file name")
        seen[name.name] = m.filename
        declared += m.file_size
        if declared > limit_bytes:
            raise ValueError(f"zip unpacks to more than {limit_bytes} bytes (its directory says)")
        files.append(m)
    return files


def _safe_extract(zf: zipfile.ZipFile, target: Path, limit_bytes: int) -> None:
    total = 0
    for m in _check_members(zf, limit_bytes):
        # flat: the readers want scanNNN.pose / scanNNN.frames in one folder
        out = target / PurePosixPath(m.filename.replace("\\", "/")).name
        with zf.open(m) as src, open(out, "wb") as dst:
            # counted as it is inflated: a member may unpack to more than it declares
            while chunk := src.read(_CHUNK):
                total += len(chunk)
                if total > limit_bytes:
                    raise ValueError(f"zip unpacks to more than {limit_bytes} bytes")
                dst.write(chunk)


def read_upload(data: bytes, file_name: str, fmt: str | None = None, limit_bytes: int = 500 * 1024 * 1024
                ) -> tuple[Trajectory, str]:
    """(trajectory, format) of an uploaded file."""
    from ...formats.trajectories import detect_trajectory_format, read_trajectory

    if fmt is not None and fmt not in UPLOAD_FORMATS:
        raise ValueError(f"format {fmt!r}: one of {', '.join(UPLOAD_FORMATS)}")
    base = Path(file_name).name or "upload.txt"
    with tempfile.TemporaryDirectory(prefix="refpath-upload-") as tmp:
        tmp_path = Path(tmp)
        if base.lower().endswith(".zip") or data[:4] == b"PK\x03\x04":
            folder = tmp_path / "unzipped"
            folder.mkdir()
            try:
                with zipfile.ZipFile(__import__("io").BytesIO(data)) as zf:
                    _safe_extract(zf, folder, limit_bytes)
            except (zipfile.BadZipFile, zlib.error, EOFError, NotImplementedError, RuntimeError) as e:
                # a damaged archive, a compression method zipfile lacks, a password
                raise ValueError(f"{base}: not a readable zip file ({type(e).__name__}: {e})") from None
            except ValueError as e:
                raise ValueError(f"{base}: {e}") from None
            path = folder
        else:
            # the name only lends its extension to the readers' format detection: "..",
            # "a\\b" or control characters must not become a path
            safe = re.sub(r"[^\w.+-]", "_", base, flags=re.ASCII).lstrip(".") or "upload.txt"
            path = tmp_path / safe
            path.write_bytes(data)
        fmt = fmt or detect_trajectory_format(path)
        if fmt is None or fmt not in UPLOAD_FORMATS:
            raise ValueError(f"{base}: cannot tell the trajectory format; name it with ?format= "
                             f"({', '.join(UPLOAD_FORMATS)})")
        try:
            traj = read_trajectory(path, fmt)
        except FormatError as e:
            raise ValueError(str(e).replace(str(path), base).replace(str(tmp_path), "")) from None
    if len(traj) == 0:
        raise ValueError(f"{base}: no poses")
    return traj, fmt
