"""Every committed leaderboard table has the schema the writers promise and names a commit of this
repository's history, clean, with the ``recon`` command that made it."""

from __future__ import annotations

import json
import re
import subprocess
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parent.parent
LEADERBOARD = ROOT / "leaderboard"
#: JSON in leaderboard/ that is not a table (named, so that a table that lost its keys fails instead)
NOT_TABLES = {"arm_planning_tasks.json"}
TABLES = sorted(p for p in LEADERBOARD.glob("*.json") if p.name not in NOT_TABLES)
#: known departures from the schema, each strict: the test fails once the file is fixed, so that the
#: entry is removed with it
KNOWN: dict[tuple[str, str], str] = {}


def _params(check: str) -> list[Any]:
    out = []
    for p in TABLES:
        reason = KNOWN.get((p.stem, check))
        marks = [pytest.mark.xfail(strict=True, reason=reason)] if reason else []
        out.append(pytest.param(p, id=p.stem, marks=marks))
    return out


def _load(path: Path) -> dict[str, Any]:
    data = json.loads(path.read_text())
    assert isinstance(data, dict), f"{path.name}: not a JSON object"
    return data


def test_the_leaderboard_has_its_tables() -> None:
    stems = {p.stem for p in TABLES}
    want = {"planning", "planning_scale", "arm_planning", "execution", "oracle", "robustness"}
    assert want | {"learning", "kinematics", "throughput"} <= stems


@pytest.mark.parametrize("path", _params("keys"))
def test_table_keys_and_provenance(path: Path) -> None:
    data = _load(path)
    assert {"title", "provenance", "columns", "rows"} <= set(data)
    assert isinstance(data["title"], str) and data["title"]
    prov = data["provenance"]
    assert set(prov) == {"commit", "command", "machine", "date"}
    assert all(isinstance(v, str) and v for v in prov.values())
    assert re.fullmatch(r"\d{4}-\d\d-\d\d \d\d:\d\d UTC", prov["date"]), prov["date"]
    cols = data["columns"]
    assert isinstance(cols, list) and cols and all(isinstance(c, str) for c in cols)
    assert len(set(cols)) == len(cols), "a column named twice"
    assert isinstance(data["rows"], list) and data["rows"]


@pytest.mark.parametrize("path", _params("rows"))
def test_every_row_has_exactly_the_columns(path: Path) -> None:
    data = _load(path)
    cols = set(data["columns"])
    for i, row in enumerate(data["rows"]):
        assert isinstance(row, dict) and set(row) == cols, (
            f"row {i}: missing {sorted(cols - set(row))}, extra {sorted(set(row) - cols)}"
        )


@pytest.mark.parametrize("path", _params("command"))
def test_command_is_a_recon_command(path: Path) -> None:
    assert _load(path)["provenance"]["command"].startswith("recon ")


def _git(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True)


@pytest.mark.parametrize("path", _params("commit"))
def test_commit_is_clean_and_an_ancestor_of_head(path: Path) -> None:
    commit = _load(path)["provenance"]["commit"]
    # a +dirty result ran on uncommitted code: nobody can check it out again
    assert not commit.endswith("+dirty"), f"{path.name} was made from a dirty tree ({commit})"
    assert re.fullmatch(r"[0-9a-f]{40}", commit), f"{path.name}: commit {commit!r} is not a full hash"
    try:
        inside = _git("rev-parse", "--is-inside-work-tree")
    except OSError:
        pytest.skip("no git")
    if inside.returncode != 0 or inside.stdout.strip() != "true":
        pytest.skip("not a git checkout")
    if _git("cat-file", "-e", f"{commit}^{{commit}}").returncode != 0:
        if _git("rev-parse", "--is-shallow-repository").stdout.strip() == "true":
            pytest.skip(f"{commit[:12]} is not in this shallow clone")
        pytest.fail(f"{path.name}: commit {commit} is not in this repository")
    ancestor = _git("merge-base", "--is-ancestor", commit, "HEAD")
    assert ancestor.returncode == 0, f"{path.name}: {commit} is not an ancestor of HEAD"
