"""The results page (``recon page``): every leaderboard table rendered with its exact numbers, checked in
the generated HTML and, after the page's script ran, in headless Chromium's DOM."""

from __future__ import annotations

import json
import math
import shutil
import subprocess
from html.parser import HTMLParser
from pathlib import Path
from typing import Any

import pytest

from maniskill_recon.bench.results_page import is_table, write_results_page
from maniskill_recon.cli import EXIT_BAD_INPUT, EXIT_OK, main

LEADERBOARD = Path(__file__).resolve().parent.parent / "leaderboard"


class PageParser(HTMLParser):
    """The tables (columns, rows of cell attributes), provenance lists and media of a page."""

    def __init__(self) -> None:
        super().__init__()
        self.body: dict[str, str] = {}
        self.tables: dict[str, dict[str, Any]] = {}
        self.prov: dict[str, dict[str, str]] = {}
        self.media: list[str] = []
        self._table: dict[str, Any] | None = None
        self._prov: dict[str, str] | None = None
        self._field: str | None = None

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        a = {k: v or "" for k, v in attrs}
        if tag == "body":
            self.body = a
        elif tag == "table" and "board" in a.get("class", "").split():
            self._table = {"rows_attr": int(a["data-rows"]), "columns": [], "th": [], "rows": []}
            self.tables[a["data-table"]] = self._table
        elif self._table is not None and tag == "th":
            self._table["columns"].append(a["data-col"])
            self._table["th"].append(a)
        elif self._table is not None and tag == "tr" and "data-row" in a:
            self._table["rows"].append({"index": int(a["data-row"]), "cells": []})
        elif self._table is not None and tag == "td":
            self._table["rows"][-1]["cells"].append(a)
        elif tag == "dl" and "prov" in a.get("class", ""):
            self._prov = self.prov.setdefault(a["data-table"], {})
        elif self._prov is not None and tag in ("code", "dd"):
            cls = a.get("class")
            if cls in ("commit", "command", "machine", "date"):
                self._field = cls
                self._prov[cls] = ""
        elif tag in ("img", "video"):
            self.media.append(a["src"])

    def handle_data(self, data: str) -> None:
        if self._prov is not None and self._field:
            self._prov[self._field] += data

    def handle_endtag(self, tag: str) -> None:
        if tag == "table":
            self._table = None
        elif tag == "dl":
            self._prov = None
        elif tag in ("code", "dd"):
            self._field = None


def parse(html_text: str) -> PageParser:
    p = PageParser()
    p.feed(html_text)
    p.close()
    return p


def json_tables(leaderboard_dir: Path) -> dict[str, dict[str, Any]]:
    out = {}
    for path in sorted(leaderboard_dir.glob("*.json")):
        data = json.loads(path.read_text())
        if is_table(data):
            out[path.stem] = data
    return out


def _same(got: Any, want: Any) -> bool:
    if isinstance(want, float) and math.isnan(want):
        return isinstance(got, float) and math.isnan(got)
    # True == 1 in Python: a bool shown for an int (or back) is a wrong number too
    return type(got) is type(want) and got == want


def mismatches(page: PageParser, tables: dict[str, dict[str, Any]]) -> list[str]:
    """Every way the page differs from the JSON tables (empty when it shows them exactly)."""
    bad = []
    if set(page.tables) != set(tables):
        bad.append(f"tables {sorted(page.tables)} != {sorted(tables)}")
    for stem, data in tables.items():
        t = page.tables.get(stem)
        if t is None:
            continue
        if t["columns"] != data["columns"]:
            bad.append(f"{stem}: columns {t['columns']} != {data['columns']}")
            continue
        if len(t["rows"]) != len(data["rows"]) or t["rows_attr"] != len(data["rows"]):
            bad.append(f"{stem}: {len(t['rows'])} rows on the page, {len(data['rows'])} in the JSON")
        if sorted(r["index"] for r in t["rows"]) != list(range(len(data["rows"]))):
            bad.append(f"{stem}: row indices are not a permutation of the JSON's rows")
            continue
        for r in t["rows"]:
            want_row = data["rows"][r["index"]]
            for col, cell in zip(data["columns"], r["cells"], strict=True):
                if col not in want_row:
                    if "data-missing" not in cell:
                        bad.append(f"{stem} row {r['index']} {col}: no value in the JSON, one on the page")
                elif "data-value" not in cell:
                    bad.append(f"{stem} row {r['index']} {col}: no data-value on the page")
                elif not _same(json.loads(cell["data-value"]), want_row[col]):
                    bad.append(f"{stem} row {r['index']} {col}: {cell['data-value']} != {want_row[col]!r}")
        want_prov = {k: data["provenance"][k] for k in ("commit", "command", "machine", "date")}
        if page.prov.get(stem) != want_prov:
            bad.append(f"{stem}: provenance {page.prov.get(stem)} != {want_prov}")
    return bad


@pytest.fixture
def board(tmp_path: Path) -> Path:
    """A snapshot of the leaderboard tables (benchmarks may rewrite the real ones while tests run)."""
    out = tmp_path / "leaderboard"
    out.mkdir()
    for f in [*LEADERBOARD.glob("*.json"), *LEADERBOARD.glob("*.md")]:
        shutil.copy(f, out / f.name)
    return out


def test_the_page_shows_every_table_exactly(board: Path) -> None:
    page_path, tables = write_results_page(board)
    assert page_path == board / "index.html"
    want = json_tables(board)
    assert len(want) >= 9 and [t.stem for t in tables][:3] == ["planning", "planning_scale", "arm_planning"]
    page = parse(page_path.read_text())
    assert mismatches(page, want) == []
    assert "arm_planning_tasks" not in page.tables  # a task list, not a table
    text = page_path.read_text()
    assert "<script>" in text and "http://" not in text and "https://" not in text  # inline, offline


def test_a_changed_number_is_caught(board: Path) -> None:
    page = write_results_page(board)[0]
    data = json.loads((board / "throughput.json").read_text())
    data["rows"][0]["sync_vector_env"] += 1e-9  # invisible in the rounded display, not in data-value
    (board / "throughput.json").write_text(json.dumps(data))
    bad = mismatches(parse(page.read_text()), json_tables(board))
    assert len(bad) == 1 and bad[0].startswith("throughput row 0 sync_vector_env")
    del data["rows"][-1]
    (board / "throughput.json").write_text(json.dumps(data))
    assert any("rows on the page" in m for m in mismatches(parse(page.read_text()), json_tables(board)))


def test_figures_and_video_resolve_from_the_page(tmp_path: Path) -> None:
    out = tmp_path / "page" / "index.html"
    write_results_page(LEADERBOARD, out)
    page = parse(out.read_text())
    assert any(src.endswith("videos/default16.mp4") for src in page.media)
    assert {"handling_clip.mp4", "walkstep_clip.mp4"} <= {Path(src).name for src in page.media}
    assert sum(src.endswith(".png") for src in page.media) >= 3
    assert not any(src.endswith("index.png") for src in page.media)  # the page's own screenshot
    for src in page.media:
        assert not src.startswith("/") and (out.parent / src).resolve().is_file(), src


def test_cli_writes_the_page_and_refuses_bad_input(board: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = board / "index.html"
    assert main(["page", "--leaderboard-dir", str(board)]) == EXIT_OK
    assert out.is_file() and "tables" in capsys.readouterr().err
    before = out.read_bytes()
    assert main(["page", "--leaderboard-dir", str(board / "nope")]) == EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no such leaderboard directory" in err
    (board / "oracle.json").write_text('{"title": "x", "rows": [')
    assert main(["page", "--leaderboard-dir", str(board)]) == EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "oracle.json" in err and "JSON" in err
    (board / "oracle.json").write_text('{"title": "x", "columns": ["a"], "rows": []}')
    assert main(["page", "--leaderboard-dir", str(board)]) == EXIT_BAD_INPUT
    assert "missing provenance" in capsys.readouterr().err
    assert out.read_bytes() == before  # a failed run leaves the old page as it was
    assert [p.name for p in board.glob(".index.html.*")] == []


def _sorted_indices(rows: list[dict[str, Any]], col: str, desc: bool) -> list[int]:
    """The order the page's script must give: values (numbers) sorted, ties by JSON order, nulls last."""
    present = [i for i, r in enumerate(rows) if r.get(col) is not None]
    absent = [i for i, r in enumerate(rows) if r.get(col) is None]
    present.sort(key=lambda i: (-rows[i][col] if desc else rows[i][col], i))
    return present + absent


def test_headless_chromium_renders_the_page(board: Path, tmp_path: Path) -> None:
    chromium = shutil.which("chromium")
    if chromium is None:
        pytest.skip("no chromium on PATH: bash scripts/setup.sh installs Debian's chromium package")
    page = write_results_page(board)[0]
    # the script sorts on load from the hash, since --dump-dom cannot click
    url = page.as_uri() + "#sort=planning.gap_to_opt_pct.desc"
    cmd = [chromium, "--headless", "--no-sandbox", "--disable-gpu", f"--user-data-dir={tmp_path / 'prof'}"]
    dom = subprocess.run([*cmd, "--dump-dom", url], capture_output=True, text=True, timeout=120, check=True)
    shown = parse(dom.stdout)
    assert shown.body.get("data-ready") == "1", "the page's script did not run"
    assert shown.body.get("data-sorted") == "planning.gap_to_opt_pct"
    want = json_tables(board)
    assert mismatches(shown, want) == []
    for t in shown.tables.values():
        assert t["th"] and all(th.get("data-sortable") == "1" for th in t["th"])
    planning = shown.tables["planning"]
    order = [r["index"] for r in planning["rows"]]
    rows = want["planning"]["rows"]
    assert order == _sorted_indices(rows, "gap_to_opt_pct", desc=True)
    assert order != list(range(len(rows)))  # the sort moved rows: the check above is not vacuous
    sorted_th = [th for th in planning["th"] if th.get("aria-sort")]
    assert [(th["data-col"], th["aria-sort"]) for th in sorted_th] == [("gap_to_opt_pct", "descending")]
