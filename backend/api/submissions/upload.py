"""An uploaded trajectory file -> Trajectory, through the format readers.

Readers take paths, so the bytes go to a private temporary folder first; a zip (of
3DTK .pose/.frames files) is unpacked there with every member checked to stay inside
it. Error messages name the uploaded file, not the temporary path.
"""

from __future__ import annotations

import tempfile
import zipfile
from pathlib import Path, PurePosixPath

from ...algorithms.trajectory import Trajectory
from ...errors import FormatError

UPLOAD_FORMATS = ("tum", "kitti", "csv", "frames", "pose")
MAX_ZIP_MEMBERS = 100_000


def _safe_extract(zf: zipfile.ZipFile, target: Path, limit_bytes: int) -> None:
    total = 0
    members = zf.infolist()
    if len(members) > MAX_ZIP_MEMBERS:
        raise ValueError(f"zip holds {len(members)} files; at most {MAX_ZIP_MEMBERS}")
    for m in members:
        if m.is_dir():
            continue
        name = PurePosixPath(m.filename)
        if name.is_absolute() or ".." in name.parts:
            raise ValueError(f"zip member {m.filename!r} points outside the archive")
        total += m.file_size
        if total > limit_bytes:
            raise ValueError(f"zip unpacks to more than {limit_bytes} bytes")
        # flat: the readers want scanNNN.pose / scanNNN.frames in one folder
        (target / name.name).write_bytes(zf.read(m))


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
            except zipfile.BadZipFile as e:
                raise ValueError(f"{base}: not a readable zip file ({e})") from None
            path = folder
        else:
            path = tmp_path / base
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
