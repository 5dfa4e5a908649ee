"""Generate the bundled spacecraft tasks (run: ``python assets/spacecraft/make_spacecraft.py``).

- ``default16``: the paper-like 16-module spacecraft. Initial = the stowed 4x2x2 launch block;
  target = the deployed layout: core bus at the origin on a structural spine along x, solar (power)
  wings along +-y facing +z, batteries and communication on top (antennas up), cameras forward
  (lenses +x), propulsion aft (nozzles -x).
- ``station16``: a different 16-module structure for the generalisation test (an L-shaped chain
  folded into a compact cross-shaped station), with other type counts.
- ``line6``, ``tee8``: small tasks for tests.

A module's functional face is its local +z face (face 4); the target fixes the orientation of
functional modules and leaves structure and batteries free (null faces). Layouts are written
literally below; only the stowed orientations come from a seeded generator.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from maniskill_recon.model.files import task_from_dict, write_json_atomic  # noqa: E402
from maniskill_recon.model.orientation import NUM_ORIENTATIONS, orientation_to_faces  # noqa: E402

IDENTITY = ["+x", "+y", "-x", "-y", "+z", "-z"]
FACING = {  # functional face (local +z) pointing to ...
    "+z": IDENTITY,
    "+x": ["-z", "+y", "+z", "-y", "+x", "-x"],
    "-x": ["+z", "+y", "-z", "-y", "-x", "+x"],
    "+y": ["-x", "+z", "+x", "-z", "+y", "-y"],
}
FREE_TYPES = {"structure", "battery"}

DEFAULT_TARGET = [
    ("core", (0, 0, 0), "+z"),
    ("structure", (1, 0, 0), None),
    ("structure", (-1, 0, 0), None),
    ("structure", (2, 0, 0), None),
    ("battery", (0, 0, 1), None),
    ("battery", (1, 0, 1), None),
    ("power", (0, 1, 0), "+z"),
    ("power", (0, 2, 0), "+z"),
    ("power", (0, -1, 0), "+z"),
    ("power", (0, -2, 0), "+z"),
    ("communication", (0, 0, 2), "+z"),
    ("communication", (1, 0, 2), "+z"),
    ("camera", (3, 0, 0), "+x"),
    ("camera", (2, 0, -1), "+x"),
    ("propulsion", (-2, 0, 0), "-x"),
    ("propulsion", (-1, 0, -1), "-x"),
]
# the stowed launch block: x in -1..2, y in 0..1, z in 0..1, core at the origin
DEFAULT_INITIAL = [
    ("core", (0, 0, 0)),
    ("power", (1, 0, 0)),
    ("power", (2, 0, 0)),
    ("power", (-1, 0, 0)),
    ("power", (-1, 1, 0)),
    ("structure", (0, 1, 0)),
    ("structure", (1, 1, 0)),
    ("battery", (2, 1, 0)),
    ("camera", (0, 0, 1)),
    ("camera", (1, 0, 1)),
    ("communication", (2, 0, 1)),
    ("communication", (-1, 0, 1)),
    ("propulsion", (-1, 1, 1)),
    ("propulsion", (0, 1, 1)),
    ("battery", (1, 1, 1)),
    ("structure", (2, 1, 1)),
]

STATION_TARGET = [
    ("core", (0, 0, 0), "+z"),
    ("structure", (1, 0, 0), None),
    ("structure", (-1, 0, 0), None),
    ("structure", (0, 1, 0), None),
    ("structure", (0, -1, 0), None),
    ("power", (2, 0, 0), "+z"),
    ("power", (-2, 0, 0), "+z"),
    ("power", (0, 2, 0), "+z"),
    ("power", (0, -2, 0), "+z"),
    ("battery", (0, 0, 1), None),
    ("communication", (0, 0, 2), "+z"),
    ("communication", (1, 0, 1), "+z"),
    ("camera", (1, 1, 0), "+x"),
    ("camera", (-1, -1, 0), "+y"),
    ("propulsion", (0, 0, -1), "+z"),
    ("propulsion", (-1, 0, -1), "-x"),
]
STATION_INITIAL = [
    ("core", (0, 0, 0)),
    ("structure", (1, 0, 0)),
    ("power", (2, 0, 0)),
    ("power", (3, 0, 0)),
    ("structure", (4, 0, 0)),
    ("power", (5, 0, 0)),
    ("power", (6, 0, 0)),
    ("battery", (6, 1, 0)),
    ("structure", (6, 2, 0)),
    ("communication", (6, 3, 0)),
    ("camera", (6, 4, 0)),
    ("structure", (6, 5, 0)),
    ("communication", (6, 6, 0)),
    ("camera", (-1, 0, 0)),
    ("propulsion", (-2, 0, 0)),
    ("propulsion", (-3, 0, 0)),
]

LINE6_TARGET = [
    ("core", (0, 0, 0), "+z"),
    ("power", (0, 1, 0), "+z"),
    ("power", (0, -1, 0), "+z"),
    ("camera", (1, 0, 0), "+x"),
    ("structure", (-1, 0, 0), None),
    ("propulsion", (-2, 0, 0), "-x"),
]
LINE6_INITIAL = [
    ("core", (0, 0, 0)),
    ("structure", (1, 0, 0)),
    ("camera", (2, 0, 0)),
    ("power", (3, 0, 0)),
    ("power", (4, 0, 0)),
    ("propulsion", (5, 0, 0)),
]

TEE8_TARGET = [
    ("core", (0, 0, 0), "+z"),
    ("structure", (0, 0, 1), None),
    ("structure", (0, 0, 2), None),
    ("power", (1, 0, 2), "+z"),
    ("power", (-1, 0, 2), "+z"),
    ("camera", (1, 0, 0), "+x"),
    ("communication", (0, 1, 0), "+z"),
    ("propulsion", (0, 0, -1), "-x"),
]
TEE8_INITIAL = [
    ("core", (0, 0, 0)),
    ("power", (1, 0, 0)),
    ("power", (2, 0, 0)),
    ("structure", (0, 1, 0)),
    ("camera", (0, 2, 0)),
    ("structure", (-1, 0, 0)),
    ("communication", (-1, 1, 0)),
    ("propulsion", (-2, 0, 0)),
]


def build(name: str, initial: list, target: list, seed: int) -> dict:
    rng = np.random.default_rng(seed)
    modules = []
    for mid, (kind, cell) in enumerate(initial):
        faces = IDENTITY if mid == 0 else orientation_to_faces(int(rng.integers(NUM_ORIENTATIONS)))
        modules.append({"id": mid, "type": kind, "cell": list(cell), "faces": faces})
    entries = [
        {"type": kind, "cell": list(cell), "faces": None if kind in FREE_TYPES else FACING[facing]}
        for kind, cell, facing in target
    ]
    data = {"format": "recon-task/1", "name": name, "modules": modules, "target": entries}
    task_from_dict(data)  # refuse to write an invalid asset
    return data


def main() -> None:
    out = Path(__file__).resolve().parent
    for name, initial, target, seed in (
        ("default16", DEFAULT_INITIAL, DEFAULT_TARGET, 16),
        ("station16", STATION_INITIAL, STATION_TARGET, 17),
        ("line6", LINE6_INITIAL, LINE6_TARGET, 6),
        ("tee8", TEE8_INITIAL, TEE8_TARGET, 8),
    ):
        write_json_atomic(out / f"{name}.task.json", build(name, initial, target, seed))
        print(f"wrote {name}.task.json")


if __name__ == "__main__":
    main()
