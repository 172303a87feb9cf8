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
import io
import json
import math
import os
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from cavlc.errors import CavlcError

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
    """Give ``tmp`` (a ``mkstemp`` file, mode 0600) the usual mode of a new file and rename it to ``target``."""
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)
    os.replace(tmp, target)


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file beside it and a rename."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".part", dir=target.parent)
    try:
        with os.fdopen(fd, "wb") as handle:
            handle.write(data)
        publish(Path(tmp), target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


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


def read_trace(path: str | Path) -> tuple[dict[str, list[Any]], dict[str, Any]]:
    """Read a trace written by :func:`write_trace`: ``(columns, metadata)``.

    CSV cells are read back as int, float (empty = NaN) or str.
    """
    fmt = trace_format(path)
    if not Path(path).is_file():
        raise TraceFileError(f"{path}: expected a trace file, found no such file")
    if fmt == ".csv":
        with open(path, encoding="utf-8", newline="") as handle:
            first = handle.readline()
            if not first.startswith(f"# {META_KEY} "):
                raise TraceFileError(f"{path}:1:1: expected a '# {META_KEY} {{...}}' first line, found {first[:40]!r}")
            try:
                metadata = json.loads(first[len(META_KEY) + 3 :])
            except json.JSONDecodeError as exc:
                raise TraceFileError(
                    f"{path}:1:{exc.pos + len(META_KEY) + 4}: expected JSON metadata, found {exc.msg}"
                ) from None
            reader = csv.reader(handle)
            try:
                names = next(reader)
            except StopIteration:
                raise TraceFileError(f"{path}:2:1: expected a header row, found the end of the file") from None
            columns: dict[str, list[Any]] = {n: [] for n in names}
            for row in reader:
                if len(row) != len(names):
                    raise TraceFileError(
                        f"{path}:{reader.line_num + 1}:1: expected {len(names)} cells, found {len(row)}"
                    )
                for name, cell in zip(names, row, strict=True):
                    columns[name].append(_parse(cell))
        return columns, metadata
    import pyarrow.parquet as pq

    try:
        table = pq.read_table(path)
    except Exception as exc:  # pyarrow raises several types for a bad file
        raise TraceFileError(f"{path}: expected a Parquet trace, found an unreadable file ({exc})") from None
    raw = (table.schema.metadata or {}).get(META_KEY.encode())
    if raw is None:
        raise TraceFileError(f"{path}: expected '{META_KEY}' metadata in the Parquet schema, found none")
    return {name: table.column(name).to_pylist() for name in table.column_names}, json.loads(raw)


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
