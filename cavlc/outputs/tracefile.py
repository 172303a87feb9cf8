"""Per-step trace files: CSV or Parquet by the file's extension.

A trace is a table of columns (one row per vehicle per step) plus a small
metadata mapping (the geometry and limits the independent safety check
needs, so that a trace can be checked from the file alone). In CSV the
metadata is the first line, ``# cavlc-trace {json}``; in Parquet it is the
schema's key-value metadata under ``cavlc-trace``.

Files are written beside their target and renamed into place, so a run that
fails or is killed never leaves a half-written file under the target name.
"""

from __future__ import annotations

import csv
import glob
import io
import json
import math
import os
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from cavlc.errors import CavlcError, output_error

META_KEY = "cavlc-trace"
FORMATS = (".csv", ".parquet")


class TraceFileError(CavlcError):
    """A trace file that cannot be written or read."""


def trace_format(path: str | Path) -> str:
    suffix = Path(path).suffix.lower()
    if suffix not in FORMATS:
        raise TraceFileError(
            f"{path}: expected a trace file name ending in .csv or .parquet, found {suffix or 'none'!r}"
        )
    return suffix


def publish(tmp: Path, target: Path) -> None:
    """Give ``tmp`` (a ``mkstemp`` file, mode 0600, written and fsynced) the usual mode of a new file, rename
    it to ``target`` and fsync the directory, so that the new name survives a crash."""
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)
    os.replace(tmp, target)
    _fsync_dir(target.parent)


def durable_replace(tmp: Path, target: Path) -> None:
    """Fsync the finished file ``tmp``, rename it to ``target``, fsync the directory."""
    fd = os.open(tmp, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
    os.replace(tmp, target)
    _fsync_dir(target.parent)


def _fsync_dir(directory: Path) -> None:
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:  # a directory that cannot be opened for reading: the rename stands, unsynced
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def temporary_beside(target: Path) -> tuple[int, Path]:
    """A new temporary file beside ``target`` (``.NAME.XXXX.part``), first removing those a killed run left
    there; raises :class:`~cavlc.errors.OutputError` when the directory cannot take it."""
    for stale in target.parent.glob(f".{glob.escape(target.name)}.*.part"):
        stale.unlink(missing_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".part", dir=target.parent)
    return fd, Path(tmp)


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file beside it: written, fsynced, then renamed, so that
    ``path`` holds either its old content or all of ``data``. On any failure the temporary file is
    removed and the error is an :class:`~cavlc.errors.OutputError` naming the path and the cause (exit 2
    for a bad path, 3 for a full disk or a file-size limit)."""
    target = Path(path)
    tmp: Path | None = None
    try:
        if target.is_dir():
            raise IsADirectoryError(21, "Is a directory")
        target.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = temporary_beside(target)
        with os.fdopen(fd, "wb") as handle:
            handle.write(data)
            handle.flush()
            os.fsync(handle.fileno())
        publish(tmp, target)
    except OSError as exc:
        if tmp is not None:
            tmp.unlink(missing_ok=True)
        blocked = in_the_way(target) if isinstance(exc, FileExistsError) else ""
        if blocked:  # mkdir met a file where a directory of the path would be
            exc = NotADirectoryError(20, blocked)
        raise output_error(path, exc) from None
    except BaseException:
        if tmp is not None:
            tmp.unlink(missing_ok=True)
        raise


def in_the_way(target: Path) -> str:
    """Why no file can be written at ``target``, as far as can be seen before writing ('' if nothing is in
    the way): it is a directory, or a file stands where a directory of its path would be."""
    if target.is_dir():
        return "Is a directory"
    for parent in target.parents:
        if parent.exists():
            return "" if parent.is_dir() else f"Not a directory: {parent}"
    return ""


def atomic_write_text(path: str | Path, text: str) -> None:
    """:func:`atomic_write_bytes` of ``text`` in UTF-8."""
    atomic_write_bytes(path, text.encode("utf-8"))


def write_trace(path: str | Path, columns: Mapping[str, Sequence[Any]], metadata: Mapping[str, Any]) -> None:
    """Write a trace table; the format follows the extension (.csv or .parquet)."""
    fmt = trace_format(path)
    lengths = {len(v) for v in columns.values()}
    if len(lengths) > 1:
        raise ValueError(f"trace columns differ in length: {sorted(lengths)}")
    meta = json.dumps(dict(metadata), sort_keys=True)
    if fmt == ".csv":
        buffer = io.StringIO()
        buffer.write(f"# {META_KEY} {meta}\n")
        writer = csv.writer(buffer, lineterminator="\n")
        names = list(columns)
        writer.writerow(names)
        for row in zip(*(columns[n] for n in names), strict=True):
            writer.writerow([_cell(v) for v in row])
        atomic_write_bytes(path, buffer.getvalue().encode("utf-8"))
        return
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pa.table({name: list(values) for name, values in columns.items()})
    table = table.replace_schema_metadata({META_KEY: meta})
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink)
    atomic_write_bytes(path, sink.getvalue().to_pybytes())


def _cell(value: Any) -> str:
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else ("" if math.isnan(value) else repr(value))
    if hasattr(value, "item"):  # numpy scalar
        return _cell(value.item())
    return str(value)


#: Longest CSV cell read [characters]: a trace's cells are numbers and short names.
MAX_CELL = 1024
#: Largest step index accepted (a day at 1 ms steps is 8.64e7).
MAX_STEP = 10**9


def read_trace(path: str | Path) -> tuple[dict[str, list[Any]], dict[str, Any]]:
    """Read a trace written by :func:`write_trace`: ``(columns, metadata)``.

    CSV cells are read back as int, float (empty = NaN) or str. Anything that keeps the file from being
    read (not a file, not UTF-8, a malformed row, metadata that is not a JSON object) is a
    :class:`TraceFileError` naming the file and line; :func:`check_trace_values` then checks the values.
    """
    fmt = trace_format(path)
    p = Path(path)
    if p.is_dir():
        raise TraceFileError(f"{path}: expected a trace file, found a directory")
    if not p.is_file():
        raise TraceFileError(f"{path}: expected a trace file, found no such file")
    try:
        if fmt == ".csv":
            return _read_csv(path)
        return _read_parquet(path)
    except OSError as exc:
        raise TraceFileError(f"{path}: expected a readable trace file, found {exc.strerror or exc}") from None


#: Largest trace file read [bytes]: a trace of the largest run (1,000,000 rows) is about 150 MB as CSV.
MAX_TRACE_BYTES = 512 * 1024 * 1024


def _read_csv(path: str | Path) -> tuple[dict[str, list[Any]], dict[str, Any]]:
    with open(path, "rb") as file:
        raw = file.read(MAX_TRACE_BYTES + 1)  # the limit applies while reading
    if len(raw) > MAX_TRACE_BYTES:
        raise TraceFileError(f"{path}: expected a trace of at most {MAX_TRACE_BYTES} bytes, found more")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw.count(b"\n", 0, exc.start) + 1
        raise TraceFileError(
            f"{path}:{line}: expected UTF-8 text, found the byte 0x{raw[exc.start]:02x}, which is not UTF-8"
        ) from None
    if "\x00" in text:
        line = text.count("\n", 0, text.index("\x00")) + 1
        raise TraceFileError(f"{path}:{line}: expected text, found a NUL byte")
    handle = io.StringIO(text, newline="")
    first = handle.readline()
    if not first.startswith(f"# {META_KEY} "):
        raise TraceFileError(f"{path}:1:1: expected a '# {META_KEY} {{...}}' first line, found {first[:40]!r}")
    metadata = _metadata(path, first[len(META_KEY) + 3 :], column_offset=len(META_KEY) + 4)
    limit = csv.field_size_limit()
    csv.field_size_limit(MAX_CELL)
    try:
        reader = csv.reader(handle)
        try:
            names = next(reader)
        except StopIteration:
            raise TraceFileError(f"{path}:2:1: expected a header row, found the end of the file") from None
        columns: dict[str, list[Any]] = {n: [] for n in names}
        if len(columns) != len(names):
            raise TraceFileError(f"{path}:2:1: expected distinct column names, found {names}")
        for row in reader:
            if len(row) != len(names):
                raise TraceFileError(f"{path}:{reader.line_num + 1}:1: expected {len(names)} cells, found {len(row)}")
            for name, cell in zip(names, row, strict=True):
                columns[name].append(_parse(cell))
    except csv.Error as exc:
        raise TraceFileError(
            f"{path}:{reader.line_num + 1}: expected CSV cells of at most {MAX_CELL} characters, found {exc}"
        ) from None
    finally:
        csv.field_size_limit(limit)
    return columns, metadata


def _read_parquet(path: str | Path) -> tuple[dict[str, list[Any]], dict[str, Any]]:
    import pyarrow.parquet as pq

    if Path(path).stat().st_size > MAX_TRACE_BYTES:
        raise TraceFileError(f"{path}: expected a trace of at most {MAX_TRACE_BYTES} bytes, found more")
    try:
        table = pq.read_table(path)
    except Exception as exc:  # pyarrow raises several types for a bad file
        raise TraceFileError(f"{path}: expected a Parquet trace, found an unreadable file ({exc})") from None
    raw = (table.schema.metadata or {}).get(META_KEY.encode())
    if raw is None:
        raise TraceFileError(f"{path}: expected '{META_KEY}' metadata in the Parquet schema, found none")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise TraceFileError(f"{path}: expected UTF-8 '{META_KEY}' metadata, found bytes that are not") from None
    metadata = _metadata(path, text, column_offset=None)
    return {name: table.column(name).to_pylist() for name in table.column_names}, metadata


def _metadata(path: str | Path, text: str, column_offset: int | None) -> dict[str, Any]:
    """The trace's metadata: a JSON object."""
    where = f"{path}:1" if column_offset is not None else f"{path}: {META_KEY} metadata"
    try:
        value = json.loads(text)
    except json.JSONDecodeError as exc:
        col = f":{exc.pos + column_offset}" if column_offset is not None else ""
        raise TraceFileError(f"{where}{col}: expected JSON metadata, found {exc.msg}") from None
    except RecursionError:
        raise TraceFileError(f"{where}: expected JSON metadata, found nesting too deep to read") from None
    if not isinstance(value, dict):
        raise TraceFileError(f"{where}: expected JSON metadata that is an object, found {type(value).__name__}")
    return value


#: Columns the safety check reads, by what each must hold: finite numbers, integers, non-empty names.
FINITE_COLUMNS = ("t", "x", "y", "v", "heading")
INTEGER_COLUMNS = ("step", "lane_change", "lane")
NAME_COLUMNS = ("vehicle", "role", "phase")
#: Metadata the check needs: positive lengths and step, non-negative gaps.
POSITIVE_META = ("vehicle_length_m", "vehicle_width_m", "buffer_radius_m", "lane_width_m", "step_s")
NON_NEGATIVE_META = ("l1_m", "l2_m")


def check_trace_values(path: str | Path, columns: Mapping[str, Sequence[Any]], metadata: Mapping[str, Any]) -> None:
    """Raise :class:`TraceFileError` for any value the safety check cannot trust: a position, speed,
    time or heading that is missing or not finite (a NaN position hides an overlap), a step or lane that
    is not an integer in range, an empty vehicle name, geometry that is missing, not finite, or not
    positive. The first problem is named with its row (the CSV line is the row + 2) and column."""
    needed = (*INTEGER_COLUMNS, *FINITE_COLUMNS, *NAME_COLUMNS)
    missing = [c for c in needed if c not in columns]
    if missing:
        raise TraceFileError(f"{path}: expected the trace columns {', '.join(missing)}, found none of that name")
    for key in (*POSITIVE_META, *NON_NEGATIVE_META):
        value = metadata.get(key)
        ok = isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
        if not ok or (key in POSITIVE_META and value <= 0) or value < 0:  # type: ignore[operator]
            rule = "a positive number" if key in POSITIVE_META else "a number >= 0"
            raise TraceFileError(f"{path}: metadata {key}: expected {rule}, found {value!r}")

    def bad(name: str, row: int, expected: str, value: Any) -> TraceFileError:
        shown = "nothing" if value is None or (isinstance(value, float) and math.isnan(value)) else repr(value)
        return TraceFileError(f"{path}: row {row + 1}, column {name}: expected {expected}, found {shown}")

    for name in FINITE_COLUMNS:
        for row, value in enumerate(columns[name]):
            if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
                raise bad(name, row, "a finite number", value)
    for name in INTEGER_COLUMNS:
        low = 0 if name == "step" else -1
        for row, value in enumerate(columns[name]):
            if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= MAX_STEP:
                raise bad(name, row, f"an integer from {low} to {MAX_STEP}", value)
    for name in NAME_COLUMNS:
        for row, value in enumerate(columns[name]):
            if not isinstance(value, str) or not value:
                raise bad(name, row, "a name", value)


def _parse(cell: str) -> Any:
    if cell == "":
        return math.nan
    try:
        return int(cell)
    except ValueError:
        pass
    try:
        return float(cell)
    except ValueError:
        return cell
