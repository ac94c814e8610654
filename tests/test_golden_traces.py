"""The shipped missions' traces, pinned: each mission's trace.csv against the one
recorded in tests/golden/ (every row, every column). A change of behaviour anywhere
between the scenario file and the trace (the controller, the perception, the
backends' sensors and physics, the loop) shows here as the first row and column
that moved.

The comparison allows what a different CPU's floating point can move (numpy's
vectorised transcendental functions differ by a few ulps between instruction sets)
and nothing a change of behaviour moves: 1e-6 of each value, plus 1e-6 in its unit
(m, rad, px, s); integer and flag columns, and the row count, exactly. Rendered
missions are left out (the software renderer's rasterisation may differ across
CPUs by more); their perception is checked against exact geometry elsewhere.

PyBullet's contact dynamics amplify those few ulps: its missions' traces part by
more than any tolerance between CPUs of different instruction sets (an AVX2 EPYC's
paper mission moves by 4e-6 rad at row 32 and ends a row longer than the first
recording's). So a PyBullet mission has one recording per instruction set seen,
``NAME.ISA.csv.gz`` beside ``NAME.csv.gz`` (numpy's x86-64 level, ``x86_v3``), and
its trace must equal one of them; a change of behaviour moves it off every one.

A deliberate change of behaviour is recorded with

    HARNESS_UPDATE_GOLDEN=1 python -m pytest tests/test_golden_traces.py

(a PyBullet mission's into this machine's ``NAME.ISA.csv.gz``; the others' stale
recordings are removed) and its diff reviewed like code."""

from __future__ import annotations

import csv
import gzip
import io
import math
import os
import platform
from pathlib import Path

import pytest

from harness.run import run_scenario
from harness.scenario import SCENARIO_DIR, load_scenario

GOLDEN = Path(__file__).parent / "golden"
RTOL = ATOL = 1e-6


def _id(m) -> str:
    name, driver, sensors = m
    return f"{name}-{driver}" + (f"-{sensors}" if sensors else "")


MISSIONS = [(name, "kinematic", None) for name in
            ("paper", "nominal", "obstacle_only", "occlusion_only", "posts", "paper_dead_time")]
MISSIONS += [pytest.param(m, marks=[pytest.mark.pybullet, pytest.mark.slow], id=_id(m))
             for m in (("paper", "pybullet", "geometric"), ("posts", "pybullet", "geometric"))]


def _trace(tmp_path: Path, name: str, driver: str, sensors: str | None) -> str:
    options = {"sensors": sensors} if sensors else {}
    run_scenario(load_scenario(SCENARIO_DIR / f"{name}.yaml"), driver, tmp_path, plots=False, video=False,
                 driver_options=options)
    return (tmp_path / "trace.csv").read_bytes().decode()


def _cells(text: str) -> tuple[list[str], list[list[str]]]:
    rows = list(csv.reader(io.StringIO(text)))
    return rows[0], rows[1:]


def _same(a: str, b: str) -> bool:
    if a == b:
        return True
    try:
        x, y = float(a), float(b)
    except ValueError:
        return False
    if math.isnan(x) or math.isnan(y):
        return False            # NaN only where it was
    if x.is_integer() and y.is_integer():
        return x == y           # counts and flags exactly
    return abs(x - y) <= ATOL + RTOL * abs(y)


def first_difference(got: str, want: str) -> str | None:
    """Where trace ``got`` departs from ``want``, or None."""
    (hg, rg), (hw, rw) = _cells(got), _cells(want)
    if hg != hw:
        return f"columns differ: {sorted(set(hg) ^ set(hw))} (or their order)"
    for i, (a, b) in enumerate(zip(rg, rw)):
        for col, x, y in zip(hw, a, b):
            if not _same(x, y):
                return f"row {i + 1} (t = {b[0]} s), column {col}: {x!r}, recorded {y!r}"
    if len(rg) != len(rw):
        return f"{len(rg)} rows, recorded {len(rw)}"
    return None


def test_the_comparison_sees_a_moved_value_a_flag_and_a_row():
    want = "t,x,occlu\n0.0,1.0,0\n0.15,1.5,1\n"
    assert first_difference(want, want) is None
    assert first_difference("t,x,occlu\n0.0,1.0000000001,0\n0.15,1.5,1\n", want) is None     # an ulp's worth
    assert "column x" in first_difference("t,x,occlu\n0.0,1.00001,0\n0.15,1.5,1\n", want)
    assert "column occlu" in first_difference("t,x,occlu\n0.0,1.0,0\n0.15,1.5,0\n", want)
    assert "1 rows, recorded 2" in first_difference("t,x,occlu\n0.0,1.0,0\n", want)
    assert "column x" in first_difference("t,x,occlu\n0.0,nan,0\n0.15,1.5,1\n", want)
    assert "columns differ" in first_difference("t,y,occlu\n0.0,1.0,0\n0.15,1.5,1\n", want)


def isa() -> str:
    """This machine's instruction-set level as numpy dispatches on it (x86_v4, x86_v3,
    x86_v2), else its architecture."""
    try:
        from numpy._core._multiarray_umath import __cpu_features__ as feats
    except ImportError:                                     # numpy < 2
        from numpy.core._multiarray_umath import __cpu_features__ as feats
    level = next((lv for lv in ("X86_V4", "X86_V3", "X86_V2") if feats.get(lv)), None)
    return (level or platform.machine()).lower()


def recordings(mission) -> list[Path]:
    """The mission's recorded traces: its one, or a PyBullet mission's one per
    instruction set."""
    stem = _id(mission)
    return sorted(GOLDEN.glob(f"{stem}.csv.gz")) + (sorted(GOLDEN.glob(f"{stem}.*.csv.gz"))
                                                     if mission[1] == "pybullet" else [])


@pytest.mark.parametrize("mission", MISSIONS, ids=_id)
def test_a_shipped_missions_trace_is_the_recorded_one(mission, tmp_path):
    got = _trace(tmp_path, *mission)
    if os.environ.get("HARNESS_UPDATE_GOLDEN") == "1":
        GOLDEN.mkdir(exist_ok=True)
        path = GOLDEN / (f"{_id(mission)}.{isa()}.csv.gz" if mission[1] == "pybullet" else f"{_id(mission)}.csv.gz")
        for old in recordings(mission):
            old.unlink()
        path.write_bytes(gzip.compress(got.encode(), mtime=0))
    diffs = {p.name: first_difference(got, gzip.decompress(p.read_bytes()).decode()) for p in recordings(mission)}
    assert diffs and any(d is None for d in diffs.values()), diffs
