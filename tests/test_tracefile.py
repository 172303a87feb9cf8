"""Trace files: CSV and Parquet round trips, metadata, atomic writes."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from cavlc.errors import CavlcError
from cavlc.outputs.tracefile import read_trace, write_trace

COLUMNS = {
    "step": [0, 0, 1, 1],
    "vehicle": ["TCAV", "lc0.FHDV1", "TCAV", "lc0.FHDV1"],
    "x": [0.0, -9.5, 5.812345678901234, -3.7],
    "slack": [0.0, math.nan, 0.25, 1e-12],
}
META = {"vehicle_length_m": 4.0, "buffer_radius_m": 3.0, "lane_width_m": 3.7}


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_round_trip_keeps_values_bit_for_bit(tmp_path: Path, suffix: str) -> None:
    path = tmp_path / f"trace{suffix}"
    write_trace(path, COLUMNS, META)
    columns, meta = read_trace(path)
    assert meta == META
    assert list(columns) == list(COLUMNS)
    for name, values in COLUMNS.items():
        for got, want in zip(columns[name], values, strict=True):
            if isinstance(want, float) and math.isnan(want):
                assert math.isnan(got)
            else:
                assert got == want and type(got) is type(want)
    assert [p.name for p in tmp_path.iterdir()] == [path.name]  # no temporary left behind


def test_unknown_extension_is_a_user_error(tmp_path: Path) -> None:
    with pytest.raises(CavlcError, match=r"\.csv or \.parquet"):
        write_trace(tmp_path / "trace.xlsx", COLUMNS, META)


def test_failed_write_leaves_no_file(tmp_path: Path) -> None:
    path = tmp_path / "trace.csv"
    with pytest.raises(ValueError):
        write_trace(path, {"a": [1, 2], "b": [1]}, META)
    assert not path.exists()
    assert list(tmp_path.iterdir()) == []


def test_csv_without_metadata_line_is_rejected_with_position(tmp_path: Path) -> None:
    path = tmp_path / "t.csv"
    path.write_text("step,x\n0,1.0\n")
    with pytest.raises(CavlcError, match=r"t\.csv:1:1: expected"):
        read_trace(path)


def test_written_files_get_the_usual_mode(tmp_path: Path) -> None:
    import os
    import stat

    path = tmp_path / "trace.csv"
    write_trace(path, COLUMNS, META)
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE(path.stat().st_mode) == 0o666 & ~umask
