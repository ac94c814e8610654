"""``harness bench --markdown`` on a fake set of figures (no bench is run, nothing is
timed): one row a figure with what it is, its goal and whether it is met; the machine
and the date above; the CLI's printing, writing and refusals; and BENCHMARKS.md's
rows described as the renderer describes them now."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from harness.cli import build_parser, main
from harness.tools import bench_markdown as BM

REPO = Path(__file__).resolve().parents[1]
HOST = {"cpu": "Test CPU 9000", "cores": "7", "os": "Linux 6.1 x86_64", "python": "3.11.9", "numpy": "2.0.1",
        "pybullet": "3.2.6", "load": "1.5"}
FIGURES = {
    "machine": "x86_64", "python": "3.11.9",                        # stated by the header line, not rows
    "control_tick_median_us": 40.0,                                # goal ≤ 100 µs: met
    "control_tick_p99_us": 150.7,                                  # no goal
    "pybullet_rendered_harness_overhead_pct": 12.5,                # goal < 10 %: not met
    "pybullet_rendered_realtime_factor_loop": 6.0,                 # goal ≥ ×6: met at the limit
    "pybullet_rendered_stage_pb_render_ms": 8.0,
    "hil_virtual_frames_ok": False,                                # goal yes: not met
    "hil_rendered_successes": "2/3",                               # goal every run: not met
    "hil_rendered_camera_offset_max_mm": None,                     # no successful run: not measured
    "pybullet_rendered_seeds_failed": [],
    "campaign_scaling_runs": 100,
    "campaign_local_w2_wall_s": 8.9,                               # ≤ 0.09 s × 100: met
    "some_new_figure": 3,                                          # not in the table's registry
}


def _tables(md: str) -> dict[str, list[list[str]]]:
    """{section heading: rows, each its cells}, the header and rule rows left out."""
    out, section = {}, None
    for line in md.splitlines():
        if line.startswith("## "):
            section = line[3:]
            out[section] = []
        elif line.startswith("| ") and section and not line.startswith(("| figure ", "| --- ")):
            out[section].append([c.strip() for c in line.strip("|").split(" | ")])
    return out


def _rows(md: str) -> dict[str, list[str]]:
    return {r[0].strip("`"): r for rows in _tables(md).values() for r in rows}


def test_each_figure_is_a_row_with_its_goal_and_verdict():
    md = BM.render(FIGURES, "harness bench --quick --markdown BENCHMARKS.md", HOST, "2027-01-02")
    rows = _rows(md)
    assert list(rows) == [k for k in FIGURES if k not in ("machine", "python")]    # every figure, in its order
    assert all(len(r) == 5 for r in rows.values())
    assert rows["control_tick_median_us"][2:] == ["40 µs", "≤ 100 µs", "met"]
    assert rows["control_tick_p99_us"][2:] == ["150.7 µs", "", ""]
    assert rows["pybullet_rendered_harness_overhead_pct"][2:] == ["12.5 %", "< 10 %", "**not met**"]
    assert rows["pybullet_rendered_realtime_factor_loop"][2:] == ["×6", "≥ ×6", "met"]
    assert rows["hil_virtual_frames_ok"][2:] == ["no", "yes", "**not met**"]
    assert rows["hil_rendered_successes"][2:] == ["2/3", "every run", "**not met**"]
    assert rows["hil_rendered_camera_offset_max_mm"][2:] == ["—", "≤ 20 mm (the stated tolerance)", "not measured"]
    assert rows["campaign_local_w2_wall_s"][3:] == ["≤ 0.09 s × runs (1,000 in ≤ 90 s)", "met"]
    assert rows["pybullet_rendered_seeds_failed"][2] == "none"
    assert "pb_render" in rows["pybullet_rendered_stage_pb_render_ms"][1]
    assert "getCameraImage" in rows["pybullet_rendered_stage_pb_render_ms"][1]
    assert rows["some_new_figure"][1:] == ["", "3", "", ""]
    tables = _tables(md)
    assert list(tables["Other figures"][0][:1]) == ["`some_new_figure`"]
    assert "control_tick_median_us" in str(tables["Control core and kinematic backend (paper mission)"])


def test_a_goal_that_scales_and_the_limits():
    figs = {"campaign_scaling_runs": 100, "campaign_local_w2_wall_s": 9.1, "control_tick_median_us": 100.0,
            "pybullet_rendered_harness_overhead_pct": 10.0, "hil_rendered_successes": "3/3",
            "hil_virtual_frames_ok": True}
    assert BM.verdict("campaign_local_w2_wall_s", 9.1, figs) == "**not met**"            # > 0.09 s × 100
    assert BM.verdict("campaign_local_w2_wall_s", 90.0, {"campaign_scaling_runs": 1000}) == "met"
    assert BM.verdict("control_tick_median_us", 100.0, figs) == "met"                    # ≤: the limit meets it
    assert BM.verdict("control_tick_median_us", 100.1, figs) == "**not met**"
    assert BM.verdict("pybullet_rendered_harness_overhead_pct", 10.0, figs) == "**not met**"   # <: it does not
    assert BM.verdict("hil_rendered_successes", "3/3", figs) == "met"
    assert BM.verdict("hil_virtual_frames_ok", True, figs) == "met"
    assert BM.verdict("control_tick_p99_us", 1e9, figs) == ""


def test_the_header_names_the_machine_the_date_and_the_command():
    md = BM.render(FIGURES, "harness bench --quick --markdown BENCHMARKS.md", HOST, "2027-01-02")
    (line,) = [ln for ln in md.splitlines() if ln.startswith("Measured ")]
    for part in ("2027-01-02", "Test CPU 9000", "7 cores", "Linux 6.1 x86_64", "Python 3.11.9", "numpy 2.0.1",
                 "pybullet 3.2.6", "load average 1.5"):
        assert part in line, part
    assert "```\nharness bench --quick --markdown BENCHMARKS.md\n```" in md
    assert "With `--quick`" in line
    assert "With `--quick`" not in BM.render(FIGURES, "harness bench --markdown B.md", HOST, "2027-01-02")
    host = BM.machine()
    assert host.keys() == HOST.keys() and all(host.values())


def test_the_cli_prints_writes_and_names_its_command(tmp_path, monkeypatch, capsys):
    import harness.tools.bench as bench

    seen = []
    monkeypatch.setattr(bench, "run_bench", lambda **kw: seen.append(kw) or dict(FIGURES))
    assert main(["bench", "--quick", "--markdown"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("# Benchmarks\n") and "```\nharness bench --quick --markdown\n```" in out
    assert _rows(out)["control_tick_median_us"][4] == "met"
    path = tmp_path / "B.md"
    assert main(["bench", "--campaign", "100", "--hil-runs", "2", "--markdown", str(path), "--json"]) == 0
    written = path.read_text(encoding="utf-8")
    assert f"harness bench --hil-runs 2 --campaign 100 --markdown {path}\n" in written
    assert _rows(written) == _rows(out)
    assert '"control_tick_median_us": 40.0' in capsys.readouterr().out          # --json still printed
    assert seen[1]["campaign"] == 100 and seen[1]["hil_runs"] == 2 and seen[0]["quick"] is True
    spaced = tmp_path / "a b.md"
    assert main(["bench", "--markdown", str(spaced)]) == 0
    assert f"harness bench --markdown '{spaced}'\n" in spaced.read_text(encoding="utf-8")     # quoted: it runs


def test_the_cli_refuses_before_measuring(tmp_path, monkeypatch, capsys):
    import harness.tools.bench as bench

    monkeypatch.setattr(bench, "run_bench", lambda **kw: pytest.fail("measured before refusing"))
    assert main(["bench", "--markdown", "--json"]) == 2
    assert "--json would print over it" in capsys.readouterr().err
    assert main(["bench", "--markdown", str(tmp_path / "no" / "B.md")]) == 2
    assert f"--markdown {tmp_path / 'no' / 'B.md'}: its folder does not exist" in capsys.readouterr().err
    assert main(["bench", "--markdown", str(tmp_path)]) == 2
    assert f"--markdown {tmp_path}: a folder" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main(["bench", "--markdown", ""])
    assert exc.value.code == 2 and "an empty path" in capsys.readouterr().err


def test_benchmarks_md_is_the_renderers_output():
    """Every row of the shipped BENCHMARKS.md is a figure the renderer knows, with the
    description and goal it gives now, and the command in the file is one the CLI takes."""
    md = (REPO / "BENCHMARKS.md").read_text(encoding="utf-8")
    rows = _rows(md)
    assert len(rows) > 50 and "control_tick_median_us" in rows
    for key, (_, what, _, goal, met) in rows.items():
        d = BM.describe(key)
        assert d is not None, f"BENCHMARKS.md: {key}: not described by harness/tools/bench_markdown.py"
        assert (what, goal) == (d[2], d[3].text if d[3] else ""), key
        assert met in (("met", "**not met**", "not measured") if d[3] else ("",)), key
    command = re.search(r"```\n(harness bench [^\n]*)\n```", md).group(1)
    args = build_parser(command.split()[1:]).parse_args(command.split()[1:])
    assert args.markdown == "BENCHMARKS.md"


def test_the_sonar_ring_figures_are_measured_and_described():
    """``harness bench --sonar-ring``'s figures: both scenes timed (values not judged
    here), their obstacle counts those the scenes hold, each a row the renderer knows."""
    from harness.scenario import SCENARIO_DIR, load_scenario
    from harness.tools.bench import sonar_ring_cost

    sc = load_scenario(SCENARIO_DIR / "paper.yaml")
    room = load_scenario(SCENARIO_DIR / "room_furnished.yaml")
    res = sonar_ring_cost(sc, 1)
    # each cylinder and the post a circle, each box (and the board) four faces and four edges
    assert res["sonar_ring_paper_obstacles"] == len(sc.obstacles) + 1 + 8
    assert res["sonar_ring_room_obstacles"] == len(room.obstacles) + 1 + 8 * (len(room.boxes) + 1)
    assert res["sonar_ring_paper_ms"] > 0 and res["sonar_ring_room_ms"] > 0
    assert all(BM.describe(k) is not None for k in res)
