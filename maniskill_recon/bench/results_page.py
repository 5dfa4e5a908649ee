"""The results page: one static HTML file with every leaderboard table, its provenance, the figures and
the video (``recon page``).

The page is self-contained (CSS and the sorting script inline, figures and the video by relative path),
so it opens from ``file://`` with no server and no network. Every table cell carries its exact JSON
value in ``data-value`` (``json.dumps`` of it: floats round-trip exactly) next to a rounded display form,
and every row its index in the JSON's ``rows`` in ``data-row``, so a test can compare the rendered page
with the JSON whatever order the rows were sorted into.
"""

from __future__ import annotations

import html
import json
import math
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from maniskill_recon.model.errors import ReconError
from maniskill_recon.model.files import write_text_atomic

#: the sections in reading order (the pipeline's); any other table follows, by file name
ORDER = (
    "planning",
    "planning_scale",
    "arm_planning",
    "execution",
    "oracle",
    "robustness",
    "depth_docking",
    "learning",
    "lowlevel",
    "kinematics",
    "throughput",
)
SECTION_NAMES = {
    "planning": "Planning",
    "planning_scale": "Planning at scale",
    "arm_planning": "Executable planning",
    "execution": "Execution in physics",
    "oracle": "Executability oracle",
    "robustness": "Robustness",
    "depth_docking": "Depth-based docking",
    "learning": "Learning",
    "lowlevel": "Learned low-level control",
    "kinematics": "Kinematics",
    "throughput": "Planning env throughput",
}
TABLE_KEYS = ("title", "provenance", "columns", "rows")
PROVENANCE_KEYS = ("commit", "command", "machine", "date")
PAGE_NAME = "index.html"
#: the page's own screenshot lives beside the figures but is not one
SCREENSHOT_NAME = "index.png"


@dataclass(frozen=True)
class Table:
    """One leaderboard table as the page shows it."""

    stem: str
    title: str
    provenance: dict[str, str]
    columns: list[str]
    rows: list[dict[str, Any]]
    notes: str


def is_table(data: object) -> bool:
    """A leaderboard table file has ``columns`` and ``rows``; other JSON (task lists) is not one."""
    return isinstance(data, dict) and "columns" in data and "rows" in data


def load_tables(leaderboard_dir: str | os.PathLike[str]) -> list[Table]:
    """Every table in ``leaderboard_dir/*.json``, in :data:`ORDER`; :class:`ReconError` on bad input."""
    root = Path(leaderboard_dir)
    if not root.is_dir():
        raise ReconError(f"{root}: no such leaderboard directory")
    tables = []
    for path in sorted(root.glob("*.json")):
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
            raise ReconError(f"{path}: not readable JSON: {err}") from None
        if is_table(data):
            tables.append(_table(path, data))
    if not tables:
        raise ReconError(f"{root}: no leaderboard table (*.json with columns and rows)")
    rank = {stem: i for i, stem in enumerate(ORDER)}
    return sorted(tables, key=lambda t: (rank.get(t.stem, len(ORDER)), t.stem))


def _table(path: Path, data: dict[str, Any]) -> Table:
    missing = [k for k in TABLE_KEYS if k not in data]
    if missing:
        raise ReconError(f"{path}: missing {', '.join(missing)}")
    prov, columns, rows = data["provenance"], data["columns"], data["rows"]
    if not isinstance(prov, dict) or any(not isinstance(prov.get(k), str) for k in PROVENANCE_KEYS):
        raise ReconError(f"{path}: provenance needs the strings {', '.join(PROVENANCE_KEYS)}")
    if not isinstance(columns, list) or not all(isinstance(c, str) for c in columns):
        raise ReconError(f"{path}: columns must be a list of strings")
    if not isinstance(rows, list) or not all(isinstance(r, dict) for r in rows):
        raise ReconError(f"{path}: rows must be a list of objects")
    notes = data.get("notes")
    if not isinstance(notes, str):
        notes = _md_notes(path.with_suffix(".md"))
    return Table(path.stem, str(data["title"]), prov, columns, rows, notes)


def _md_notes(md: Path) -> str:
    """The paragraphs after the table in ``stem.md``: the writers keep the column notes only there."""
    try:
        lines = md.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError):
        return ""
    last = max((i for i, line in enumerate(lines) if line.startswith("|")), default=None)
    return "" if last is None else "\n".join(lines[last + 1 :]).strip()


def cell_value(v: Any) -> str:
    """The exact value for ``data-value``: JSON, so that ``json.loads`` gives back what the file holds."""
    return json.dumps(v, sort_keys=True, ensure_ascii=False)


def display(v: Any) -> str:
    """A rounded, readable form of a cell (the exact value stays in ``data-value``)."""
    if v is None:
        return "\u2014"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        if not math.isfinite(v):
            return str(v)
        if v == 0:
            return "0"
        # ".4g" of 12,345.6 is "1.235e+04": big numbers read better whole, with separators
        return f"{v:,.0f}" if abs(v) >= 1e4 else f"{v:.4g}"
    if isinstance(v, int):
        return f"{v:,}" if abs(v) >= 1e4 else str(v)
    if isinstance(v, str):
        return v
    return cell_value(v)


def _e(text: str) -> str:
    return html.escape(text, quote=True)


def _inline_md(text: str) -> str:
    """Escaped text with Markdown's `code` spans kept as code (the notes are written for Markdown)."""
    return re.sub(r"`([^`]+)`", r"<code>\1</code>", _e(text))


def _rel(target: Path, page_dir: Path) -> str:
    return Path(os.path.relpath(target.resolve(), page_dir.resolve())).as_posix()


def _render_table(t: Table, page_dir: Path, leaderboard_dir: Path) -> str:
    head = "".join(f'<th scope="col" data-col="{_e(c)}">{_e(c)}</th>' for c in t.columns)
    body = []
    for i, row in enumerate(t.rows):
        cells = []
        for c in t.columns:
            if c not in row:  # a column this row does not have (a plan row of the execution table)
                cells.append('<td data-missing="1">\u2014</td>')
                continue
            v = row[c]
            num = isinstance(v, int | float) and not isinstance(v, bool)
            cls = ' class="num"' if num else ""
            tip = f' title="{_e(repr(v))}"' if isinstance(v, float) else ""
            cells.append(f'<td{cls} data-value="{_e(cell_value(v))}"{tip}>{_e(display(v))}</td>')
        body.append(f'<tr data-row="{i}">{"".join(cells)}</tr>')
    p = t.provenance
    files = " ".join(
        f'<a href="{_e(_rel(leaderboard_dir / f"{t.stem}.{ext}", page_dir))}">{t.stem}.{ext}</a>'
        for ext in ("md", "csv", "json")
        if (leaderboard_dir / f"{t.stem}.{ext}").exists()
    )
    notes = "".join(f"<p>{_inline_md(par)}</p>" for par in t.notes.split("\n\n") if par.strip())
    name = SECTION_NAMES.get(t.stem, t.stem)
    title = "" if t.title == name else f'<p class="title">{_e(t.title)}</p>\n'
    return f"""<section id="{_e(t.stem)}">
<h2>{_e(name)}</h2>
{title}<dl class="prov" data-table="{_e(t.stem)}">
<dt>commit</dt><dd><code class="commit">{_e(p["commit"])}</code></dd>
<dt>command</dt><dd><code class="command">{_e(p["command"])}</code></dd>
<dt>machine</dt><dd class="machine">{_e(p["machine"])}</dd>
<dt>date</dt><dd class="date">{_e(p["date"])}</dd>
<dt>files</dt><dd>{files}</dd>
</dl>
<div class="scroll">
<table class="board" id="t-{_e(t.stem)}" data-table="{_e(t.stem)}" data-rows="{len(t.rows)}">
<thead><tr>{head}</tr></thead>
<tbody>
{chr(10).join(body)}
</tbody>
</table></div>
{notes}
</section>"""


#: the paper's figures (``recon figures``) by file name: their captions on the page
PAPER_FIGURES = {
    "fig10_configurations.png": "Fig. 10: the two configurations, initial and target",
    "fig11_handling_path.png": "Fig. 11: the handling path of one carry (retreat, swing, dock)",
    "fig12_sequence.png": "Fig. 12: the executed sequence, a snapshot at each move's end",
}


def find_figures(leaderboard_dir: Path) -> list[Path]:
    """The figures: the paper's (``figures/``, written by ``recon figures``) first, then ``*.png``
    of the leaderboard and of its ``videos/`` (not the page's screenshot)."""
    pngs = [leaderboard_dir / "figures" / name for name in PAPER_FIGURES]
    pngs = [p for p in pngs if p.is_file()]
    pngs += sorted(leaderboard_dir.glob("*.png")) + sorted((leaderboard_dir / "videos").glob("*.png"))
    return [p for p in pngs if p.name != SCREENSHOT_NAME]


#: One scripted episode of each ManiSkill task (``recon demos clip``), shown under the video.
CLIPS = {"handling_clip.mp4": "SpacecraftHandling-v1", "walkstep_clip.mp4": "SpacecraftWalkStep-v1"}


def _clips(videos: Path, page_dir: Path) -> str:
    found = [(videos / name, env) for name, env in CLIPS.items() if (videos / name).is_file()]
    return "".join(
        f'<figure><video controls preload="metadata" src="{_e(_rel(v, page_dir))}"></video>'
        f"<figcaption>{_e(env)}: one randomised episode, scripted</figcaption></figure>"
        for v, env in found
    )


def render_page(tables: list[Table], leaderboard_dir: Path, page_dir: Path) -> str:
    """The whole page as a string (deterministic: the same files give the same bytes)."""
    nav = [f'<a href="#{_e(t.stem)}">{_e(SECTION_NAMES.get(t.stem, t.stem))}</a>' for t in tables]
    figures = find_figures(leaderboard_dir)
    video = leaderboard_dir / "videos" / "default16.mp4"
    media = []
    if video.exists():
        nav.append('<a href="#video">Video</a>')
        media.append(
            '<section id="video"><h2>Video: default16 executed in SAPIEN</h2>'
            f'<video controls preload="metadata" src="{_e(_rel(video, page_dir))}"></video>'
            f'<p><a href="{_e(_rel(video, page_dir))}">default16.mp4</a> '
            "(commit, command and machine in "
            f'<a href="{_e(_rel(video.parent / "README.md", page_dir))}">videos/README.md</a>)</p>'
            f"{_clips(video.parent, page_dir)}</section>"
        )
    if figures:
        nav.append('<a href="#figures">Figures</a>')
        figs = "".join(
            f'<figure><a href="{_e(_rel(f, page_dir))}"><img loading="lazy" src="{_e(_rel(f, page_dir))}" '
            f'alt="{_e(f.stem)}"></a><figcaption>{_e(PAPER_FIGURES.get(f.name, f.name))}</figcaption>'
            "</figure>"
            for f in figures
        )
        media.append(f'<section id="figures"><h2>Figures</h2><div class="figs">{figs}</div></section>')
    sections = "\n".join(_render_table(t, page_dir, leaderboard_dir) for t in tables)
    return f"""<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>maniskill-recon results</title>
<style>{_CSS}</style>
</head>
<body>
<header>
<h1>maniskill-recon: results</h1>
<p>Every table below is a leaderboard file, with the commit, command, machine and date that produced
it. Click a column header to sort. Regenerate this page with <code>recon page</code>.</p>
<nav>{" ".join(nav)}</nav>
</header>
<main>
{sections}
{chr(10).join(media)}
</main>
<script>{_JS}</script>
</body>
</html>
"""


def write_results_page(
    leaderboard_dir: str | os.PathLike[str] = "leaderboard", out: str | os.PathLike[str] | None = None
) -> tuple[Path, list[Table]]:
    """Render the page of ``leaderboard_dir`` into ``out`` (default: ``leaderboard_dir/index.html``),
    atomically; return its path and the tables on it. Bad input raises :class:`ReconError` and writes
    nothing."""
    root = Path(leaderboard_dir)
    tables = load_tables(root)
    path = Path(out) if out is not None else root / PAGE_NAME
    path.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(path, render_page(tables, root, path.parent))
    return path, tables


_CSS = """
body{font:14px/1.45 system-ui,-apple-system,"Segoe UI",Roboto,sans-serif;margin:0;color:#1d2330;
background:#f6f7f9}
header{background:#1d2330;color:#eef1f6;padding:16px 24px}header h1{margin:0 0 4px;font-size:22px}
header code{color:#ffd38a}nav{display:flex;flex-wrap:wrap;gap:6px 14px;margin-top:8px}
nav a{color:#9cc6ff;text-decoration:none}nav a:hover{text-decoration:underline}
main{padding:8px 24px 40px}section{background:#fff;border:1px solid #dde1e8;border-radius:6px;
margin:16px 0;padding:12px 16px}h2{margin:0 0 2px;font-size:18px}p.title{margin:0 0 8px;color:#4a5263}
dl.prov{display:grid;grid-template-columns:max-content 1fr;gap:2px 12px;margin:0 0 10px;font-size:12px}
dl.prov dt{color:#6b7385}dl.prov dd{margin:0;word-break:break-all}code{font-size:12px}
.scroll{overflow-x:auto;max-height:520px;overflow-y:auto}
table.board{border-collapse:collapse;font-size:12px;white-space:nowrap}
table.board th{position:sticky;top:0;background:#e9edf3;cursor:pointer;user-select:none;padding:4px 8px;
border-bottom:2px solid #c5ccd8;text-align:left}
table.board th[aria-sort=ascending]::after{content:" \\25B2"}
table.board th[aria-sort=descending]::after{content:" \\25BC"}
table.board td{padding:3px 8px;border-bottom:1px solid #eef0f4}
td.num{text-align:right;font-variant-numeric:tabular-nums}
table.board tbody tr:nth-child(even){background:#f9fafc}table.board tbody tr:hover{background:#eef5ff}
td[data-missing]{color:#b0b6c2}section p{max-width:110ch;font-size:13px;color:#394050}
.figs{display:flex;flex-wrap:wrap;gap:16px}figure{margin:0;max-width:560px}figure img{max-width:100%;
border:1px solid #dde1e8}figcaption{font-size:12px;color:#6b7385}
video{max-width:100%;width:640px;background:#000}
"""

# Sorting compares the exact JSON values of data-value: numbers as numbers, then text, then missing
# cells. "#sort=TABLE.COLUMN[.desc]" sorts on load (a shareable view; the test uses it to check the
# handler in a headless browser, which cannot click). data-ready on <body> says the script ran.
_JS = """
(function(){
  function key(td){
    if(!td||td.hasAttribute('data-missing'))return [3,0];
    var v;try{v=JSON.parse(td.getAttribute('data-value'));}catch(e){v=td.getAttribute('data-value');}
    if(v===null)return [3,0];
    if(typeof v==='number')return [0,v];
    if(typeof v==='boolean')return [1,v?1:0];
    return [2,String(v)];
  }
  function cmp(a,b){
    if(a[0]!==b[0])return a[0]-b[0];
    if(a[0]===2)return a[1].localeCompare(b[1],undefined,{numeric:true});
    return a[1]-b[1];
  }
  function sortBy(th,desc){
    var table=th.closest('table'),tbody=table.tBodies[0],idx=th.cellIndex;
    var rows=Array.prototype.slice.call(tbody.rows);
    rows.sort(function(r1,r2){
      var k1=key(r1.cells[idx]),k2=key(r2.cells[idx]);
      var c=(k1[0]===3||k2[0]===3)?cmp(k1,k2):(desc?-cmp(k1,k2):cmp(k1,k2));
      return c||(+r1.getAttribute('data-row'))-(+r2.getAttribute('data-row'));
    });
    rows.forEach(function(r){tbody.appendChild(r);});
    Array.prototype.forEach.call(table.tHead.rows[0].cells,function(h){h.removeAttribute('aria-sort');});
    th.setAttribute('aria-sort',desc?'descending':'ascending');
  }
  document.querySelectorAll('table.board th').forEach(function(th){
    th.addEventListener('click',function(){sortBy(th,th.getAttribute('aria-sort')==='ascending');});
    th.setAttribute('data-sortable','1');
  });
  var m=/^#sort=([^.]+)\\.(.+?)(\\.desc)?$/.exec(decodeURIComponent(location.hash));
  if(m){
    var th=document.querySelector('#t-'+CSS.escape(m[1])+' th[data-col="'+CSS.escape(m[2])+'"]');
    if(th){sortBy(th,!!m[3]);document.body.setAttribute('data-sorted',m[1]+'.'+m[2]);}
  }
  document.body.setAttribute('data-ready','1');
})();
"""
