"""``harness campaign FAMILY --sweep KEY=...``: each level runs the scenarios a plain
campaign runs with that key set another way (``--control``, an edited base
scenario), the sweep's value replaces the family's draw, the rates and the level
where success falls below 90 % follow from the counts, a second call resumes, and
a bad option exits 2 with nothing written."""

from __future__ import annotations

import csv
import json
import os
from pathlib import Path

import pytest

from harness.campaign import Campaign, Spec
from harness.campaign.stats import wilson
from harness.campaign.sweep import format_sweep, summarise_sweep
from harness.cli import main
from harness.config import load_yaml
from harness.scenario import scenario_to_dict
from tests.helpers import assert_figure

REPO = Path(__file__).resolve().parents[1]
FAMILIES = REPO / "configs" / "campaigns"
VARIES = {"wall_time_s", "tick_ms", "harness_ms", "attempts"}     # the columns that may differ between executions
SMALL = ["--n", "16", "--driver", "kinematic", "--workers", "2", "--quiet"]


def _rows(folder: Path) -> dict[int, dict]:
    with open(folder / "runs.csv", newline="") as fh:
        return {int(r["index"]): {k: v for k, v in r.items() if k not in VARIES} for r in csv.DictReader(fh)}


def _docs(camp: Campaign) -> dict[int, dict]:
    """The scenario documents the campaign's workers get, by index."""
    return {d.index: scenario_to_dict(d.scenario) for d in camp.draws() if d.scenario is not None}


@pytest.mark.slow
def test_control_levels_equal_plain_campaigns_with_that_control(tmp_path):
    out = tmp_path / "sweep"
    assert main(["campaign", "posts", *SMALL, "--out", str(out), "--sweep", "control.occlusion=avoid,both"]) == 0
    for i, mode in enumerate(("avoid", "both")):
        plain = tmp_path / mode
        assert main(["campaign", "posts", *SMALL, "--out", str(plain), "--control", f"occlusion={mode}"]) == 0
        assert _rows(out / f"level-{i}") == _rows(plain)
    sw = json.loads((out / "sweep.json").read_text())
    assert [lv["values"] for lv in sw["levels"]] == [{"control.occlusion": "avoid"}, {"control.occlusion": "both"}]
    for i, lv in enumerate(sw["levels"]):
        rows = _rows(out / f"level-{i}").values()
        rated = [r for r in rows if r["outcome"] not in ("rejected", "error")]
        k = sum(r["outcome"] == "success" for r in rated)
        assert (lv["n"], lv["successes"]) == (len(rated), k)
        assert lv["success"]["wilson95"] == [round(x, 4) for x in wilson(k, len(rated))]
    assert_figure(out / "sweep.png")
    assert "| level |" in (out / "sweep.md").read_text()


@pytest.mark.slow
def test_an_impairment_level_is_the_family_on_an_edited_base_scenario(tmp_path):
    """Level 0 of a dead-time sweep gives the workers the documents, and runs.csv the
    rows, of a campaign whose base scenario states that dead time itself."""
    scen = load_yaml(REPO / "configs/scenarios/nominal.yaml")
    scen.update(robot=str(REPO / "configs/robot.yaml"), control=str(REPO / "configs/controller.yaml"),
                impairments={"timing": {"dead_time_s": 0.15}})
    (tmp_path / "base.yaml").write_text(json.dumps(scen))
    fam = load_yaml(FAMILIES / "isolated.yaml")
    fam["base"] = str(REPO / "configs/scenarios/nominal.yaml")
    (tmp_path / "plain.yaml").write_text(json.dumps(fam))
    (tmp_path / "edited.yaml").write_text(json.dumps({**fam, "base": "base.yaml"}))
    out = tmp_path / "sweep"
    args = ["--out", str(out), "--sweep", "impairments.timing.dead_time_s=0.15,0.3"]
    assert main(["campaign", str(tmp_path / "plain.yaml"), *SMALL, *args]) == 0
    assert main(["campaign", str(tmp_path / "edited.yaml"), *SMALL, "--out", str(tmp_path / "edited")]) == 0
    assert _rows(out / "level-0") == _rows(tmp_path / "edited")
    level = Campaign(Spec(str(tmp_path / "plain.yaml"), 0, 16, None, "kinematic",
                          overrides=(("impairments.timing.dead_time_s", 0.15),)))
    edited = Campaign(Spec(str(tmp_path / "edited.yaml"), 0, 16, None, "kinematic"))
    docs = _docs(level)
    assert docs == _docs(edited) and docs
    assert all(d["impairments"]["timing"]["dead_time_s"] == 0.15 for d in docs.values())


def test_a_swept_key_replaces_the_draw_and_leaves_the_other_draws(tmp_path):
    fam = tmp_path / "fam.yaml"
    fam.write_text(f"extends: {FAMILIES / 'isolated.yaml'}\nname: t\nimpairments:\n"
                   "  timing: {dead_time_s: {uniform: [0.05, 0.1]}, jitter_s: {uniform: [0.0, 0.01]}}\n")
    drawn = _docs(Campaign(Spec(str(fam), 0, 30, None, "kinematic")))
    swept = _docs(Campaign(Spec(str(fam), 0, 30, None, "kinematic",
                                overrides=(("impairments.timing.dead_time_s", 0.2),))))
    assert drawn.keys() == swept.keys() and drawn
    for i, d in drawn.items():
        assert 0.05 <= d["impairments"]["timing"]["dead_time_s"] <= 0.1
        assert swept[i]["impairments"]["timing"]["dead_time_s"] == 0.2
        d["impairments"]["timing"]["dead_time_s"] = 0.2
        assert swept[i] == d                  # the jitter, the layout, the seed: as drawn


def test_the_first_level_below_90_percent_and_the_rates_follow_from_the_counts():
    def summary(k, n, collisions=0):
        counts = {o: 0 for o in ("success", "collision", "blocked", "occluded", "lost", "not_converged", "error",
                                 "rejected")}
        counts.update(success=k, collision=collisions, lost=n - k - collisions)
        return {"family": "f", "seed": 0, "driver": "kinematic", "sensors": "geometric", "rated_runs": n,
                "counts": counts, "drawn": n, "out": "x", "complete": True}

    values = [{"impairments.timing.dead_time_s": v} for v in (0.0, 0.15, 0.3)]
    sw = summarise_sweep(values, [summary(100, 100), summary(90, 100), summary(89, 100, collisions=2)])
    assert sw["first_level_below_floor"] == 2          # 90 of 100 is not below 90 %, 89 is
    assert sw["levels"][2]["collision"]["k"] == 2
    assert sw["levels"][2]["collision"]["wilson95"] == [round(x, 4) for x in wilson(2, 100)]
    assert summarise_sweep(values[:1], [summary(100, 100)])["first_level_below_floor"] is None
    lines = format_sweep(sw).splitlines()
    table = [line.strip("|").split("|") for line in lines if line.startswith("| ") and "---" not in line]
    head = [c.strip() for c in table[0]]
    assert all(len(row) == len(head) for row in table)
    assert [int(row[head.index("lost")]) for row in table[1:]] == [0, 10, 9]
    assert "below 90 % at level 2 (impairments.timing.dead_time_s = 0.3)" in format_sweep(sw)


@pytest.mark.slow
def test_the_same_sweep_again_resumes_every_level(tmp_path, capsys):
    args = ["campaign", "isolated", *SMALL, "--out", str(tmp_path), "--sweep", "control.max_estimate_age_s=10,5"]
    assert main(args) == 0
    first = {i: _rows(tmp_path / f"level-{i}") for i in (0, 1)}
    assert main(args) == 0
    for i in (0, 1):
        s = json.loads((tmp_path / f"level-{i}" / "summary.json").read_text())
        assert s["throughput"]["runs_this_invocation"] == 0 and _rows(tmp_path / f"level-{i}") == first[i]
    capsys.readouterr()
    assert main([*args[:-1], "control.max_estimate_age_s=10,6"]) == 2     # level 1 holds another campaign
    assert "level-1" in capsys.readouterr().err


@pytest.mark.parametrize("sweeps, key", [
    (["impairments.timing.dead_time_s"], "impairments.timing.dead_time_s"),
    (["timing.dead_time_s=0,0.1"], "timing.dead_time_s"),
    (["impairments.timing.dead_time=0,0.1"], "impairments.timing.dead_time"),
    (["impairments.timing.dead_time_s=0,-0.1"], "impairments.timing.dead_time_s"),
    (["impairments.timing.sonar_age_s=0,0.1"], "impairments.timing.sonar_age_s"),
    (["control.occlusion=avoid,sometimes"], "control.occlusion"),
    (["control.no_such_key=1,2"], "control.no_such_key"),
    (["impairments.timing.dead_time_s=0,0.1", "control.occlusion=avoid"], "impairments.timing.dead_time_s"),
    (["impairments.timing.dead_time_s=0,0.1", "impairments.timing.dead_time_s=0,0.2"],
     "impairments.timing.dead_time_s"),
])
def test_a_bad_sweep_exits_2_naming_the_option_and_the_key_and_writes_nothing(tmp_path, capsys, sweeps, key):
    out = tmp_path / "out"
    argv = ["campaign", "isolated", *SMALL, "--out", str(out)]
    for s in sweeps:
        argv += ["--sweep", s]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "--sweep" in err and f"{key}:" in err, err
    assert not out.exists()


def test_a_sweep_key_also_given_by_control_is_refused(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["campaign", "isolated", *SMALL, "--out", str(out), "--control", "occlusion=avoid",
                 "--sweep", "control.occlusion=avoid,both"]) == 2
    assert "control.occlusion: also given by --control" in capsys.readouterr().err and not out.exists()


@pytest.mark.slow
def test_a_sweep_on_ray_gives_the_local_levels(tmp_path):
    if os.environ.get("HARNESS_CI") != "1":
        pytest.importorskip("ray", reason="Ray is the [cluster] extra: pip install '.[cluster]'")
    sweep = ["--sweep", "control.occlusion=avoid,both"]
    assert main(["campaign", "posts", *SMALL, "--out", str(tmp_path / "local"), *sweep]) == 0
    assert main(["campaign", "posts", *SMALL, "--out", str(tmp_path / "ray"), "--backend", "ray", *sweep]) == 0
    for i in (0, 1):
        assert _rows(tmp_path / "local" / f"level-{i}") == _rows(tmp_path / "ray" / f"level-{i}")
