"""The ``recon-task/1`` and ``recon-plan/1`` JSON formats: parsing, validation, atomic writing.

Validation refuses bad input with a :class:`ReconError` whose message is one short line naming the
problem; nothing is written on failure.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

from maniskill_recon.model.errors import ReconError
from maniskill_recon.model.lattice import ORIGIN, Cell, is_connected
from maniskill_recon.model.moves import Move
from maniskill_recon.model.orientation import orientation_from_faces, orientation_to_faces
from maniskill_recon.model.spacecraft import ANCHOR_ID, Configuration
from maniskill_recon.model.task import Plan, Target, TargetEntry, Task

TASK_FORMAT = "recon-task/1"
PLAN_FORMAT = "recon-plan/1"
#: Coordinates beyond this are refused as absurd (a connected structure of n modules spans < n cells).
MAX_COORD = 1 << 20
T = TypeVar("T")


def _is_int(value: object) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _cell(value: object, where: str) -> Cell:
    if not isinstance(value, list) or len(value) != 3 or not all(_is_int(c) for c in value):
        raise ReconError(f"{where}: cell must be a list of 3 integers")
    if any(abs(c) > MAX_COORD for c in value):
        raise ReconError(f"{where}: cell {value} has an absurd coordinate (|c| > {MAX_COORD})")
    return (value[0], value[1], value[2])


def _orientation(value: object, where: str) -> int:
    try:
        return orientation_from_faces(value)
    except ReconError as err:
        raise ReconError(f"{where}: {err}") from None


def _type(value: object, where: str) -> str:
    if not isinstance(value, str) or not value.strip():
        raise ReconError(f"{where}: type must be a non-empty string")
    return value


def _fields(obj: object, keys: tuple[str, ...], where: str) -> dict[str, Any]:
    if not isinstance(obj, dict):
        raise ReconError(f"{where}: must be an object")
    for key in keys:
        if key not in obj:
            raise ReconError(f"{where}: missing field {key!r}")
    return obj


def _format(data: object, expected: str) -> dict[str, Any]:
    if not isinstance(data, dict):
        raise ReconError(f'expected a JSON object with "format": "{expected}"')
    tag = data.get("format")
    if tag != expected:
        raise ReconError(f"unsupported format tag {tag!r} (expected {expected!r})")
    return data


def task_from_dict(data: object) -> Task:
    """Validate and build a task from its JSON form."""
    data = _fields(_format(data, TASK_FORMAT), ("name", "modules", "target"), "task")
    name = data["name"]
    if not isinstance(name, str) or not name:
        raise ReconError("task: name must be a non-empty string")
    if not isinstance(data["modules"], list) or not data["modules"]:
        raise ReconError("task: modules must be a non-empty list")
    modules = []
    for n, m in enumerate(data["modules"]):
        where = f"modules[{n}]"
        m = _fields(m, ("id", "type", "cell", "faces"), where)
        if not _is_int(m["id"]) or m["id"] < 0:
            raise ReconError(f"{where}: id must be a non-negative integer")
        where = f"module {m['id']}"
        modules.append(
            (m["id"], _type(m["type"], where), _cell(m["cell"], where), _orientation(m["faces"], where))
        )
    ids = Counter(m[0] for m in modules)
    dup = [i for i, c in ids.items() if c > 1]
    if dup:
        raise ReconError(f"duplicate module id {dup[0]}")
    _no_duplicate_cells([m[2] for m in modules], "modules")
    anchor = next((m for m in modules if m[0] == ANCHOR_ID), None)
    if anchor is None:
        raise ReconError("no anchor: module 0 is missing")
    if anchor[2] != ORIGIN:
        raise ReconError(f"the anchor module 0 must sit at [0, 0, 0], not {list(anchor[2])}")
    if not is_connected([m[2] for m in modules]):
        raise ReconError("initial configuration is not face-connected")
    initial = Configuration.from_modules(modules)

    if not isinstance(data["target"], list) or not data["target"]:
        raise ReconError("task: target must be a non-empty list")
    entries = []
    for n, e in enumerate(data["target"]):
        where = f"target[{n}]"
        e = _fields(e, ("type", "cell", "faces"), where)
        faces = e["faces"]
        entries.append(
            TargetEntry(
                _type(e["type"], where),
                _cell(e["cell"], where),
                None if faces is None else _orientation(faces, where),
            )
        )
    _no_duplicate_cells([e.cell for e in entries], "target")
    if not is_connected([e.cell for e in entries]):
        raise ReconError("target configuration is not face-connected")
    have, want = Counter(initial.types), Counter(e.type for e in entries)
    if have != want:
        diff = sorted((have - want) + (want - have))
        raise ReconError(
            f"module types of initial and target differ "
            f"(type {diff[0]!r}: {have[diff[0]]} vs {want[diff[0]]})"
        )
    origin = next((e for e in entries if e.cell == ORIGIN), None)
    if origin is None or not origin.satisfied_by(initial.types[0], initial.orientations[0]):
        raise ReconError("the target moves the anchor: [0, 0, 0] must hold module 0's type and orientation")
    return Task(name, initial, Target(tuple(entries)))


def _no_duplicate_cells(cells: list[Cell], where: str) -> None:
    seen: set[Cell] = set()
    for c in cells:
        if c in seen:
            raise ReconError(f"{where}: two entries share cell {list(c)}")
        seen.add(c)


def task_to_dict(task: Task) -> dict[str, Any]:
    return {
        "format": TASK_FORMAT,
        "name": task.name,
        "modules": task.initial.to_modules(),
        "target": [
            {
                "type": e.type,
                "cell": list(e.cell),
                "faces": None if e.orientation is None else orientation_to_faces(e.orientation),
            }
            for e in task.target.entries
        ],
    }


def plan_from_dict(data: object) -> Plan:
    data = _fields(_format(data, PLAN_FORMAT), ("task", "moves"), "plan")
    if not isinstance(data["task"], str):
        raise ReconError("plan: task must be a string (the task's name)")
    if not isinstance(data["moves"], list):
        raise ReconError("plan: moves must be a list")
    return Plan(data["task"], [Move.from_dict(m, f"move {n}") for n, m in enumerate(data["moves"])])


def plan_to_dict(plan: Plan) -> dict[str, Any]:
    return {"format": PLAN_FORMAT, "task": plan.task, "moves": [m.to_dict() for m in plan.moves]}


def read_json(path: str | os.PathLike[str]) -> object:
    """Read a JSON file; unreadable files and bad JSON raise a one-line :class:`ReconError`."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ReconError(f"{p}: no such file") from None
    except (OSError, UnicodeDecodeError) as err:
        raise ReconError(f"{p}: cannot read ({err.__class__.__name__})") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as err:
        raise ReconError(f"{p}: invalid JSON at line {err.lineno} column {err.colno}: {err.msg}") from None


def _load(path: str | os.PathLike[str], parse: Callable[[object], T]) -> T:
    data = read_json(path)
    try:
        return parse(data)
    except ReconError as err:
        raise ReconError(f"{path}: {err}") from None


def load_task(path: str | os.PathLike[str]) -> Task:
    """Read and validate a ``recon-task/1`` file."""
    return _load(path, task_from_dict)


def load_plan(path: str | os.PathLike[str]) -> Plan:
    """Read a ``recon-plan/1`` file (move legality is checked by :func:`~.checker.check_plan`)."""
    return _load(path, plan_from_dict)


def dumps(data: object) -> str:
    """Compact-but-readable JSON: one module or move per line."""
    return json.dumps(data, indent=1) + "\n"


def _new_file_mode() -> int:
    """The mode a plain ``open(path, "w")`` gives a new file: 0o666 less the process umask."""
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


def write_bytes_atomic(path: str | os.PathLike[str], data: bytes) -> None:
    """Write via a temporary file in the same folder, fsync and rename: no half-written file is left."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=p.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, _new_file_mode())  # mkstemp makes the file private; keep what open() would give
        os.replace(tmp, p)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_text_atomic(path: str | os.PathLike[str], text: str) -> None:
    """:func:`write_bytes_atomic` of UTF-8 text."""
    write_bytes_atomic(path, text.encode("utf-8"))


def write_json_atomic(path: str | os.PathLike[str], data: object) -> None:
    write_text_atomic(path, dumps(data))
