"""Bad input is one line and exit 2, never a traceback (issue 16, points 3 and 5): scenario text with NUL
bytes, huge integers, numbers beyond a float; an endless file; a name the file system refuses; traces whose
values the safety check cannot trust (a NaN position would hide an overlap) or cannot read."""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
BASE = "name: bad\nlane_changes:\n  - target_lane: 1\n"


def cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "cavlc", *args], capture_output=True, text=True, cwd=ROOT, timeout=120, errors="replace"
    )


def one_clean_error(out: subprocess.CompletedProcess[str], *fragments: str) -> None:
    assert "Traceback" not in out.stderr, out.stderr
    assert out.returncode == 2, (out.returncode, out.stderr)
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1, lines
    for fragment in fragments:
        assert fragment in lines[0], lines[0]


@pytest.mark.parametrize(
    ("text", "fragments"),
    [
        (BASE + "weights: {Q: 1e400}\n", ["4:14", "weights.Q: expected a finite number", "'1e400'"]),
        (BASE + "weights: {Q: 1.0e+999}\n", ["weights.Q: expected a finite number"]),
        (BASE + "vehicle: {length: '1e400 m'}\n", ["vehicle.length", "beyond the largest number"]),
        (BASE + "road: {lanes: " + "9" * 5000 + "}\n", ["road.lanes: expected an integer of at most 100 digits"]),
        (BASE + "cav: {speed: " + "9" * 400 + "}\n", ["cav.speed: expected an integer of at most 100 digits"]),
        (BASE + "description: a\x00b\n", ["4:15", "expected printable text, found the character U+0000"]),
        (BASE + "description: a\x07b\n", ["expected printable text, found the character U+0007"]),
        (BASE + 'description: "\\ud800 x"\n', ["description: expected printable text, found the character U+D800"]),
        (BASE + 'description: "a\\0b"\n', ["found the character U+0000 (from an escape)"]),
    ],
    ids=["1e400", "1e999", "length-1e400", "5000-digits", "speed-400-digits", "nul", "bell", "surrogate", "nul-escape"],
)
def test_scenario_text_the_model_cannot_read_is_one_line(tmp_path: Path, text: str, fragments: list[str]) -> None:
    f = tmp_path / "bad.yaml"
    f.write_bytes(text.encode())
    one_clean_error(cli("validate", str(f)), f"{f}:", *fragments)


def test_an_integer_beyond_a_float_is_a_unit_error_from_python() -> None:
    """From the API (an override's value need not be text), an int too large for a float."""
    import cavlc

    with pytest.raises(cavlc.ScenarioError, match=r"cav\.speed: error: expected a speed.*an integer of 400 digits"):
        cavlc.load_scenario("single", overrides={"cav.speed": 10**399})


def test_minus_zero_is_zero(tmp_path: Path) -> None:
    """``speed_std: -0.0`` was a ValueError deep in numpy ('scale < 0')."""
    f = tmp_path / "zero.yaml"
    f.write_text(BASE + "traffic: {speed_std: -0.0 m/s}\n")
    out = cli("run", str(f), "--no-record")
    assert out.returncode == 0, out.stderr


def test_an_endless_file_is_refused_at_its_size_limit() -> None:
    out = cli("validate", "/dev/zero")
    one_clean_error(out, "/dev/zero:1:1", "expected a file of at most 4194304 bytes, found more")


def test_a_name_the_file_system_refuses_and_a_directory(tmp_path: Path) -> None:
    one_clean_error(cli("validate", "x" * 300 + ".yaml"), "File name too long")
    one_clean_error(cli("validate", str(tmp_path)), "Is a directory")
    d = tmp_path / "dir.csv"
    d.mkdir()
    one_clean_error(cli("check", str(d)), "expected a trace file, found a directory")


# --------------------------------------------------------------------------- traces


@pytest.fixture(scope="module")
def good(tmp_path_factory: pytest.TempPathFactory) -> tuple[str, list[str], list[list[str]]]:
    trace = tmp_path_factory.mktemp("trace") / "good.csv"
    assert cli("run", "single", "--no-record", "--trace", str(trace)).returncode == 0
    lines = trace.read_text().splitlines()
    return lines[0], lines[1].split(","), [line.split(",") for line in lines[2:]]


def _cell(column: str, value: str) -> Callable[[list[str], list[list[str]]], None]:
    def mutate(names: list[str], rows: list[list[str]]) -> None:
        rows[3][names.index(column)] = value

    return mutate


def _meta(key: str, value: object) -> Callable[[dict[str, object]], object]:
    def mutate(meta: dict[str, object]) -> object:
        meta[key] = value
        return meta

    return mutate


@pytest.mark.parametrize(
    ("rows", "meta", "fragments"),
    [
        (_cell("x", "nan"), None, ["row 4, column x: expected a finite number, found nothing"]),
        (_cell("x", "inf"), None, ["column x: expected a finite number, found inf"]),
        (_cell("v", ""), None, ["column v: expected a finite number, found nothing"]),
        (_cell("y", "abc"), None, ["column y: expected a finite number, found 'abc'"]),
        (_cell("step", "1.5"), None, ["column step: expected an integer"]),
        (_cell("step", "9" * 30), None, ["column step: expected an integer from 0 to 1000000000"]),
        (_cell("vehicle", ""), None, ["column vehicle: expected a name"]),
        (_cell("x", "1" * 200_000), None, ["expected CSV cells of at most 1024 characters"]),
        (None, _meta("vehicle_length_m", float("nan")), ["metadata vehicle_length_m: expected a positive number"]),
        (None, _meta("buffer_radius_m", -1.0), ["metadata buffer_radius_m: expected a positive number, found -1.0"]),
        (None, _meta("l2_m", None), ["metadata l2_m: expected a number >= 0, found None"]),
        (None, lambda meta: [1, 2], ["expected JSON metadata that is an object, found list"]),
    ],
    ids=["nan", "inf", "null", "text", "step-1.5", "step-huge", "no-name", "200k-cell", "nan-length",
         "negative-radius", "null-l2", "list-meta"],
)  # fmt: skip
def test_check_refuses_a_trace_it_cannot_trust(
    tmp_path: Path,
    good: tuple[str, list[str], list[list[str]]],
    rows: Callable[[list[str], list[list[str]]], None] | None,
    meta: Callable[[dict[str, object]], object] | None,
    fragments: list[str],
) -> None:
    head, names, body = good
    body = [list(r) for r in body]
    if rows is not None:
        rows(names, body)
    if meta is not None:
        prefix = "# cavlc-trace "
        head = prefix + json.dumps(meta(json.loads(head[len(prefix) :])))
    f = tmp_path / "t.csv"
    f.write_text("\n".join([head, ",".join(names), *(",".join(r) for r in body)]) + "\n")
    one_clean_error(cli("check", str(f)), str(f), *fragments)


def test_check_refuses_bytes_that_are_not_utf8(tmp_path: Path, good: tuple[str, list[str], list[list[str]]]) -> None:
    head, names, _ = good
    f = tmp_path / "t.csv"
    f.write_bytes(f"{head}\n{','.join(names)}\n".encode() + b"\xff\xfe\n")
    one_clean_error(cli("check", str(f)), f"{f}:3: expected UTF-8 text, found the byte 0xff")


def test_the_good_trace_still_checks(tmp_path: Path, good: tuple[str, list[str], list[list[str]]]) -> None:
    head, names, body = good
    f = tmp_path / "t.csv"
    f.write_text("\n".join([head, ",".join(names), *(",".join(r) for r in body)]) + "\n")
    out = cli("check", str(f))
    assert out.returncode == 0, out.stderr
    assert "safe" in out.stdout


# --------------------------------------------------------------------------- outputs


def test_an_output_path_that_cannot_be_written_is_exit_2(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("x")
    out = cli("run", "single", "--no-record", "--trace", str(blocker / "t.csv"))
    one_clean_error(out, f"{blocker / 't.csv'}: error: cannot write there: Not a directory: {blocker}")
    d = tmp_path / "d.csv"
    d.mkdir()
    one_clean_error(cli("run", "single", "--no-record", "--trace", str(d)), "cannot write there: Is a directory")


def test_a_full_disk_is_exit_3_and_leaves_nothing(tmp_path: Path) -> None:
    """A file-size limit (RLIMIT_FSIZE) stands for a full disk: the write fails with EFBIG."""
    import resource

    def small_files() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (2000, 2000))

    target = tmp_path / "out" / "t.csv"
    out = subprocess.run(
        [sys.executable, "-m", "cavlc", "run", "single", "--no-record", "--trace", str(target)],
        capture_output=True, text=True, cwd=ROOT, timeout=120, preexec_fn=small_files,
    )  # fmt: skip
    assert out.returncode == 3, out.stderr
    assert out.stderr.strip() == f"{target}: error: the machine failed: File too large"
    assert list(target.parent.iterdir()) == []  # no trace, no temporary file


def test_a_recording_on_a_full_disk_is_exit_3_and_leaves_nothing(tmp_path: Path) -> None:
    """Rerun's file sink, on a full disk, logged an error and hung in ``disconnect`` (or renamed a
    truncated file into place): the recording is now made in memory and written as every output is."""
    import resource

    def small_files() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (60_000, 60_000))

    target = tmp_path / "rec" / "r.rrd"
    out = subprocess.run(
        [sys.executable, "-m", "cavlc", "run", "bilane", "--out", str(target)],
        capture_output=True, text=True, cwd=ROOT, timeout=120, preexec_fn=small_files,
    )  # fmt: skip
    assert out.returncode == 3, out.stderr
    assert out.stderr.strip().splitlines()[-1] == (
        f"error: {target}: cannot write the recording: the machine failed: File too large"
    )
    assert list(target.parent.iterdir()) == []


def test_a_killed_writers_temporary_file_is_removed_by_the_next_write(tmp_path: Path) -> None:
    from cavlc.outputs.tracefile import atomic_write_bytes

    target = tmp_path / "t.csv"
    stale = tmp_path / ".t.csv.abc123.part"
    stale.write_bytes(b"half")
    other = tmp_path / ".u.csv.abc123.part"  # another target's: not ours to remove
    other.write_bytes(b"half")
    atomic_write_bytes(target, b"whole")
    assert target.read_bytes() == b"whole"
    assert not stale.exists() and other.exists()


def test_json_output_is_json_whatever_the_numbers() -> None:
    """``--json`` wrote ``Infinity`` for a number that is not finite, which is not JSON."""
    out = cli("run", "single", "--no-record", "--json")
    assert out.returncode == 0, out.stderr
    json.loads(out.stdout, parse_constant=lambda name: pytest.fail(f"{name} in --json output"))


@pytest.mark.parametrize(
    "args",
    [
        ["sweep", "fig10_location", "--set", "sweep.samples=1", "--out", "{blocker}"],
        ["scenarios", "--copy", "{blocker}/copies"],
        ["run", "single", "--out", "{blocker}/r.rrd"],
        ["run", "single", "--no-record", "--trace", "{blocker}/t.parquet"],
    ],
    ids=["sweep-out", "scenarios-copy", "run-out", "run-trace"],
)
def test_every_output_path_under_a_file_is_one_line(tmp_path: Path, args: list[str]) -> None:
    blocker = tmp_path / "a-file"
    blocker.write_text("x")
    out = cli(*(a.format(blocker=blocker) for a in args))
    assert "Traceback" not in out.stderr, out.stderr
    assert out.returncode == 2, out.stderr
    assert "cannot write there: Not a directory" in out.stderr.strip().splitlines()[-1], out.stderr
    assert blocker.read_text() == "x"


def test_calibrate_checks_its_json_path_before_calibrating(tmp_path: Path) -> None:
    blocker = tmp_path / "a-file"
    blocker.write_text("x")
    out = cli("calibrate", "--quick", "--json", str(blocker / "cal.json"))
    one_clean_error(out, f"{blocker / 'cal.json'}: error: cannot write there: Not a directory: {blocker}")
    assert out.stdout == ""  # nothing ran
