"""Shared plumbing of the text formats: strict numeric tables and atomic writes.

Reading: numpy's C `loadtxt` parses clean files fast; on any problem (or non-finite
values) a second, line-by-line pass finds the first bad line so that the error names
file and line. The slow pass is the only source of error messages.
"""

from __future__ import annotations

import contextlib
import math
import os
import tempfile
import warnings
from collections.abc import Callable, Iterable
from pathlib import Path

import numpy as np

from ..errors import FormatError

ENCODING = "latin-1"  # numbers are ASCII; latin-1 never fails on odd bytes in comments


def read_numeric_table(
    path,
    ncols: int | Iterable[int] | None = None,
    *,
    comments: str | None = "#",
    delimiter: str | None = None,
    skip_lines: int = 0,
    what: str = "data",
    allow_empty: bool = False,
) -> np.ndarray:
    """All data rows of a whitespace (or `delimiter`) separated numeric file as (R, C) float64.

    `ncols`: the allowed column counts (one int, a set, or None for any); every row must
    have the same count. `skip_lines` leading lines are ignored (headers). Blank lines and
    `comments` are skipped. Raises FormatError naming the line for a wrong column count,
    a non-numeric or non-finite value, or an empty file.
    """
    path = Path(path)
    allowed = None if ncols is None else ({ncols} if isinstance(ncols, int) else frozenset(ncols))
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "input contained no data" -> handled below
            values = np.loadtxt(path, dtype=np.float64, comments=comments, delimiter=delimiter,
                                skiprows=skip_lines, ndmin=2, encoding=ENCODING)
    except (ValueError, IndexError):
        values = None
    if values is not None and values.size and (allowed is None or values.shape[1] in allowed) \
            and np.isfinite(values).all():
        return values
    if values is not None and values.size == 0 and values.shape[0] == 0:
        if allow_empty:
            return np.zeros((0, min(allowed) if allowed else 0))
        _raise_empty(path, what)
    # Something is wrong: find the first bad line and say which.
    _locate_problem(path, allowed, comments, delimiter, skip_lines, what, allow_empty)
    raise FormatError(path, f"could not parse {what} (numpy loadtxt rejected the file)")


def _raise_empty(path, what):
    if Path(path).stat().st_size == 0:
        raise FormatError(path, f"empty file: no {what} lines")
    raise FormatError(path, f"no {what} lines (only blank lines, comments or a header)")


def iter_data_lines(path, comments="#", skip_lines=0):
    """(line_number, text) of the non-blank, non-comment lines (1-based numbers)."""
    with open(path, encoding=ENCODING, newline=None) as f:
        for no, raw in enumerate(f, start=1):
            if no <= skip_lines:
                continue
            line = raw.split(comments, 1)[0] if comments else raw
            if line.strip():
                yield no, line


def parse_fields(path, no, fields, what="value", names=None) -> list[float]:
    """Fields -> floats; FormatError naming line (and column) for non-numeric or non-finite."""
    out = []
    for k, tok in enumerate(fields):
        label = names[k] if names and k < len(names) else f"column {k + 1}"
        tok = tok.strip()
        try:
            if "_" in tok:  # Python's float() takes "1_0"; numpy and C readers do not
                raise ValueError(tok)
            v = float(tok)
        except ValueError:
            raise FormatError(path, f"{label}: {tok!r} is not a number", line=no) from None
        if not math.isfinite(v):
            raise FormatError(path, f"{label}: non-finite {what} {tok!r}", line=no)
        out.append(v)
    return out


def _locate_problem(path, allowed, comments, delimiter, skip_lines, what, allow_empty):
    lines = list(iter_data_lines(path, comments, skip_lines))
    if not lines:
        if allow_empty:
            return
        _raise_empty(path, what)
    last_no = lines[-1][0]
    expected = None
    for no, line in lines:
        fields = line.split(delimiter) if delimiter else line.split()
        n = len(fields)
        if expected is None:
            if allowed is not None and n not in allowed:
                raise FormatError(path, f"{n} columns, expected {_fmt_allowed(allowed)}", line=no)
            expected = n
        elif n != expected:
            hint = " (file truncated?)" if no == last_no and n < expected else ""
            raise FormatError(path, f"{n} columns, expected {expected} like the first {what} line{hint}", line=no)
        parse_fields(path, no, fields)


def _fmt_allowed(allowed) -> str:
    s = sorted(allowed)
    if len(s) > 2 and s[-1] - s[0] == len(s) - 1:  # a range, e.g. "x y z [more columns]"
        return f"at least {s[0]}" if s[-1] >= 32 else f"{s[0]} to {s[-1]}"
    return str(s[0]) if len(s) == 1 else " or ".join(map(str, s))


def iter_csv_records(path, text: str):
    """(line number, stripped fields) of each CSV record of `text` (the file's content);
    a record the csv module refuses (an over-long field, a stray quote) is a FormatError
    naming the line instead of a bare csv.Error."""
    import csv
    import io

    reader = csv.reader(io.StringIO(text))
    while True:
        try:
            rec = next(reader)
        except StopIteration:
            return
        except csv.Error as e:
            raise FormatError(path, f"unreadable CSV record ({e})", line=reader.line_num) from None
        yield reader.line_num, [t.strip() for t in rec]


def is_float(token: str) -> bool:
    """Whether Python's float() takes the token: to name the bad one after a bulk parse failed."""
    try:
        float(token)
        return True
    except ValueError:
        return False


def data_line_numbers(path, comments="#", skip_lines=0) -> np.ndarray:
    """1-based file line numbers of the data rows (for errors found after parsing)."""
    return np.array([no for no, _ in iter_data_lines(path, comments, skip_lines)], dtype=np.int64)


def first_line(path) -> str:
    with open(path, encoding=ENCODING, newline=None) as f:
        return f.readline()


# ---------------------------------------------------------------- writing

@contextlib.contextmanager
def atomic_path(path):
    """Yield a temporary path beside `path` (same suffix, for writers that go by it);
    rename it onto `path` only if the block succeeds, else remove it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=f".tmp{path.suffix}", dir=path.parent)
    os.close(fd)
    tmp = Path(tmp)
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        raise


def write_text_atomic(path, text: str) -> Path:
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return Path(path)


def write_bytes_atomic(path, data: bytes, durable: bool = True) -> Path:
    """Write bytes under a temporary name, fsync (when durable), then rename onto `path`."""
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        f.write(data)
        if durable:
            f.flush()
            os.fsync(f.fileno())
    return Path(path)


def format_rows(values: np.ndarray, fmt: str, sep: str = " ") -> str:
    """Rows of a 2D array as text lines, quickly ('%'-formatting the whole array at once)."""
    values = np.asarray(values, dtype=np.float64)
    if values.size == 0:
        return ""
    row = sep.join([fmt] * values.shape[1]) + "\n"
    return (row * values.shape[0]) % tuple(values.ravel().tolist())


def write_rows_atomic(path, values, fmt: str, header: str = "", sep: str = " ",
                      transform: Callable[[str], str] | None = None) -> Path:
    text = header + format_rows(values, fmt, sep)
    return write_text_atomic(path, transform(text) if transform else text)
