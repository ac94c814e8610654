"""The reference pages under docs/reference/ are what the code gives
(``python -m harness.tools.refdocs --check``), and the check does catch a stale page."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import pytest

from harness import trace
from harness.tools import refdocs

REPO = Path(__file__).resolve().parents[1]


def test_no_reference_page_is_stale(capsys):
    rc = refdocs.main(["--check"])
    assert rc == 0, capsys.readouterr().err


def test_check_names_each_stale_missing_and_foreign_page(tmp_path, capsys):
    assert refdocs.main(["--out", str(tmp_path)]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(refdocs.PAGES)
    assert refdocs.main(["--check", "--out", str(tmp_path)]) == 0
    capsys.readouterr()

    scenario = tmp_path / "scenario.md"
    text = scenario.read_text(encoding="utf-8")
    assert "| `seed` | integer |" in text
    scenario.write_text(text.replace("| `seed` | integer |", "| `seed` | number |"), encoding="utf-8")
    (tmp_path / "can-frames.md").unlink()
    (tmp_path / "old.md").write_text("# hand-written\n", encoding="utf-8")
    assert refdocs.main(["--check", "--out", str(tmp_path)]) == 1
    err = capsys.readouterr().err
    assert "scenario.md: differs from what the code gives" in err
    assert "can-frames.md: missing" in err
    assert "old.md: not a generated page" in err
    assert "cli.md" not in err and "outputs.md" not in err and "family.md" not in err     # only the stale ones
    assert "regenerate with: python -m harness.tools.refdocs --out" in err

    assert refdocs.main(["--out", str(tmp_path)]) == 0         # writing again brings every page back
    assert not (tmp_path / "old.md").exists()
    assert refdocs.main(["--check", "--out", str(tmp_path)]) == 0


def test_pages_are_deterministic_and_hold_no_absolute_path():
    first, second = refdocs.pages(), refdocs.pages()
    assert first == second
    for name, text in first.items():
        assert str(REPO) not in text and "/tmp/" not in text, name
    cli = first["cli.md"]
    assert "| `--urdf` | `URDF` | `urdf/scout.urdf` |" in cli          # a default path, relative
    assert "| `--channel` | `CHANNEL` (string) |  | hil/robot: CAN channel" in cli     # a backend's flag


def _anchors(text: str) -> set[str]:
    return {refdocs._anchor(line.lstrip("#").strip().replace("`", "")) for line in text.splitlines()
            if line.startswith("#")}


def test_every_link_of_the_pages_and_to_them_resolves():
    """Each link of a generated page, and of docs/reference.md, names a file that exists
    and, with an anchor, a heading of it."""
    folder = REPO / "docs" / "reference"
    sources = {folder / name: text for name, text in refdocs.pages().items()}
    sources[REPO / "docs" / "reference.md"] = (REPO / "docs" / "reference.md").read_text(encoding="utf-8")
    checked = 0
    for page, text in sources.items():
        for target in re.findall(r"\]\(([^)\s]+)\)", text):
            if "://" in target:
                continue
            file, _, anchor = target.partition("#")
            dest = (page.parent / file).resolve() if file else page
            assert dest.is_file(), f"{page.name}: {target}: no such file"
            if anchor and dest.suffix == ".md":
                dest_text = sources.get(dest) or dest.read_text(encoding="utf-8")
                assert anchor in _anchors(dest_text), f"{page.name}: {target}: no such heading"
            checked += 1
    assert checked > 50


def test_the_schema_pages_walk_the_nested_dataclasses():
    scenario = refdocs.pages()["scenario.md"]
    for key in ("control.d_safe", "robot.limits.dvarpi_max", "obstacles[].radius", "sensors.sonar.cutoff_deg",
                "impairments.camera.calibration_error.k1"):
        assert f"| `{key}` |" in scenario, key
    assert "`path`" not in scenario                 # the loader's own field is no key


@dataclasses.dataclass
class _Inner:
    """An inner block."""

    depth: float = 1.0          # m: how deep,
                                # and this line continues it
    label: str = "a # b"        # the string's '#' is no comment
    noted: int = dataclasses.field(default=0, metadata={"doc": "from metadata"})
    # a comment at the fields' indentation belongs to none of them
    flag: bool = False          # a flag


@dataclasses.dataclass
class _Outer:
    inner: _Inner               # the inner block
    items: list[_Inner] = dataclasses.field(default_factory=list)     # a list of them
    path: str = dataclasses.field(default="", compare=False)


@dataclasses.dataclass
class _Undocumented:
    documented: float = 0.0     # this one is
    bare: float = 0.0


def test_descriptions_come_from_trailing_comments_and_metadata():
    docs = refdocs.field_docs(_Inner)
    assert docs == {"depth": "m: how deep, and this line continues it", "label": "the string's '#' is no comment",
                    "noted": "from metadata", "flag": "a flag"}
    blocks = refdocs.blocks(_Outer)
    assert [b.key for b in blocks] == ["", "inner", "items[]"]
    assert [r[0] for r in blocks[0].rows] == ["`inner`", "`items`"]
    assert blocks[0].rows[1][1:3] == ("list of mappings ([`items[]`](#items))", "`[]`")
    assert [r[0] for r in blocks[2].rows] == ["`items[].depth`", "`items[].label`", "`items[].noted`",
                                              "`items[].flag`"]
    assert blocks[1].rows[1][2] == "`a # b`" and blocks[1].rows[3][1:3] == ("true or false", "`false`")
    assert refdocs.class_doc(_Inner) == "An inner block." and refdocs.class_doc(_Outer) == ""


def test_a_key_without_a_description_is_an_error_naming_it():
    with pytest.raises(refdocs.RefdocsError, match=r"_Undocumented\.bare \(key bare\) has no description"):
        refdocs.blocks(_Undocumented)


def test_a_trace_column_without_its_entry_is_an_error_naming_it(monkeypatch):
    docs = dict(trace.TRACE_COLUMN_DOCS)
    del docs["d_av2_m"]
    monkeypatch.setattr(trace, "TRACE_COLUMN_DOCS", {**docs, "gone": ("m", "no such column")})
    with pytest.raises(refdocs.RefdocsError, match="no entry for d_av2_m; no such column gone"):
        refdocs.outputs_page()


def test_every_figure_under_docs_img_has_its_command():
    """Each figure in docs/img is one harness command's output (harness.tools.figures),
    a command the CLI accepts, and every figure there is one of them."""
    from harness.cli import build_parser
    from harness.tools.figures import FIGURES

    img = Path(__file__).resolve().parents[1] / "docs" / "img"
    assert sorted(p.name for p in img.glob("*.png")) == sorted(FIGURES)
    for name, fig in FIGURES.items():
        args = build_parser(list(fig.command)).parse_args([*fig.command, "--out", "x"])
        assert args.func is not None, name


def test_an_unknown_figure_is_refused_naming_the_figures(capsys):
    from harness.tools.figures import main as figures_main

    with pytest.raises(SystemExit) as e:
        figures_main(["no_such.png"])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "no such figure: no_such.png" in err and "estimated_points.png" in err
