#!/usr/bin/env python3
"""Generate the visual meshes of the cube modules: ``module_<type>.glb`` next to this file.

Usage::

    python assets/modules/make_modules.py [--out DIR]

Every module is a cube of edge ``L = 0.5 m`` (``MODULE_EDGE_M``) centred at its local origin, with a
docking interface (a shallow square ring) on each face. Local faces follow the lattice model:
``0:+x 1:+y 2:-x 3:-y 4:+z 5:-z``. The functional feature of a type sits on the local +z face
(face 4):

* ``power``: a solar panel of 4 x 4 cells;
* ``communication``: an antenna dish with a feed post;
* ``camera``: a lens barrel with a glass front;
* ``propulsion``: a nozzle bell;
* ``core``, ``structure``, ``battery``: plain bodies in neutral tones; ``generic`` (used for any
  unknown type) is a plain mid-grey body.

Everything stays inside the lattice envelope ``[-L/2, L/2]^3``: the body is inset by the ring
thickness, so the rings of two docked modules touch exactly at the shared face, and the features
of the functional types sit in a shallow tray cut into the top of the body instead of sticking
out. A stowed module whose feature faces a neighbour therefore never intersects it.

The meshes are visual only; the simulator uses the plain cube as the collision shape. Each file is
one glTF binary with one PBR material per colour (SAPIEN reads glTF material colours, not vertex
colours). Files are written atomically (temporary file in the same folder, then ``os.replace``).
Only trimesh and numpy are needed; the package is not imported.
"""

from __future__ import annotations

import argparse
import os
import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np
import trimesh

HERE = Path(__file__).resolve().parent
#: Module edge (must equal maniskill_recon.kinematics.constants.MODULE_EDGE_M).
L = 0.5
H = L / 2
#: Docking ring: square annulus, outer/inner edge and thickness. The walker's 0.3 m foot plate
#: covers the ring's opening, so the ring is the visual cue of where a foot docks.
RING_OUTER, RING_INNER, RING_T = 0.36, 0.24, 0.004
#: Body edge: inset by the ring thickness so the rings, not the bodies, meet at a shared face.
BODY = L - 2 * RING_T
#: Depth of the tray in the +z face that holds a functional feature, and its wall thickness.
TRAY_DEPTH, TRAY_WALL = 0.07, 0.03
SECTIONS = 32

Color = tuple[int, int, int, int]
ALUMINIUM: Color = (200, 200, 205, 255)
BODY_COLORS: dict[str, Color] = {
    "core": (196, 170, 110, 255),  # gold-foil tone: the anchor module is easy to spot
    "structure": (170, 172, 178, 255),
    "battery": (150, 160, 150, 255),
    "generic": (135, 135, 140, 255),
    "power": (165, 165, 172, 255),
    "communication": (225, 225, 228, 255),
    "camera": (120, 120, 128, 255),
    "propulsion": (150, 140, 135, 255),
}
PLAIN_TYPES: tuple[str, ...] = ("core", "structure", "battery", "generic")

Part = tuple[trimesh.Trimesh, Color]


def box(extents: tuple[float, float, float], centre: tuple[float, float, float]) -> trimesh.Trimesh:
    return trimesh.creation.box(extents=extents, transform=trimesh.transformations.translation_matrix(centre))


def face_transform(face: int) -> np.ndarray:
    """Rotation taking the local +z face (face 4) to local face ``face``."""
    normal = np.array([[1, 0, 0], [0, 1, 0], [-1, 0, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]][face], float)
    z = np.array([0.0, 0.0, 1.0])
    if face == 4:
        return np.eye(4)
    if face == 5:
        return trimesh.transformations.rotation_matrix(np.pi, [1, 0, 0])
    return trimesh.transformations.rotation_matrix(np.pi / 2, np.cross(z, normal))


def docking_ring() -> trimesh.Trimesh:
    """Square annulus on the +z face, from the body surface out to exactly ``z = L/2``."""
    z = H - RING_T / 2
    w = (RING_OUTER - RING_INNER) / 2
    c = (RING_OUTER + RING_INNER) / 4
    bars = [
        box((RING_OUTER, w, RING_T), (0, c, z)),
        box((RING_OUTER, w, RING_T), (0, -c, z)),
        box((w, RING_INNER, RING_T), (c, 0, z)),
        box((w, RING_INNER, RING_T), (-c, 0, z)),
    ]
    return trimesh.util.concatenate(bars)


def revolve(profile: list[tuple[float, float]]) -> trimesh.Trimesh:
    """Solid of revolution about local z of an (r, z) profile polygon.

    trimesh wants a ring profile (one off the axis at both ends) repeated at its first point to
    close it; a profile that starts and ends on the axis is closed by the axis itself.
    """
    pts = np.asarray(profile, float)
    if not (pts[0, 0] == 0.0 and pts[-1, 0] == 0.0) and not np.allclose(pts[0], pts[-1]):
        pts = np.vstack([pts, pts[:1]])
    return trimesh.creation.revolve(pts, sections=SECTIONS)


def tray_body(color: Color) -> list[Part]:
    """Body with a tray of depth ``TRAY_DEPTH`` in the +z face (floor plus four rim walls)."""
    floor_top = H - RING_T - TRAY_DEPTH
    low = -BODY / 2
    parts = [box((BODY, BODY, floor_top - low), (0, 0, (floor_top + low) / 2))]
    zc = floor_top + TRAY_DEPTH / 2
    off = BODY / 2 - TRAY_WALL / 2
    inner = BODY - 2 * TRAY_WALL
    for centre, ext in (
        ((0, off, zc), (BODY, TRAY_WALL, TRAY_DEPTH)),
        ((0, -off, zc), (BODY, TRAY_WALL, TRAY_DEPTH)),
        ((off, 0, zc), (TRAY_WALL, inner, TRAY_DEPTH)),
        ((-off, 0, zc), (TRAY_WALL, inner, TRAY_DEPTH)),
    ):
        parts.append(box(ext, centre))
    return [(trimesh.util.concatenate(parts), color)]


def solar_panel() -> list[Part]:
    """4 x 4 dark-blue cells on a silver backing sheet, filling the tray."""
    floor = H - RING_T - TRAY_DEPTH
    span = BODY - 2 * TRAY_WALL - 0.01
    backing = box((span, span, 0.01), (0, 0, H - 0.016))
    pitch = span / 4
    cells = [
        box(
            (pitch - 0.008, pitch - 0.008, 0.006),
            (-span / 2 + pitch * (i + 0.5), -span / 2 + pitch * (j + 0.5), H - 0.008),
        )
        for i in range(4)
        for j in range(4)
    ]
    # A central pylon carries the panel above the tray floor (gap = the stowed hinge space).
    pylon = trimesh.creation.cylinder(radius=0.03, height=H - 0.021 - floor, sections=SECTIONS)
    pylon.apply_translation((0, 0, (H - 0.021 + floor) / 2))
    return [
        (backing, (210, 210, 215, 255)),
        (trimesh.util.concatenate(cells), (25, 40, 110, 255)),
        (pylon, ALUMINIUM),
    ]


def antenna_dish() -> list[Part]:
    """Parabolic dish (a thin shell of revolution) opening towards +z, with a feed post."""
    floor = H - RING_T - TRAY_DEPTH
    radius, depth, shell = 0.19, 0.05, 0.008
    rs = np.linspace(0.0, radius, 12)
    inner = [(r, floor + 0.01 + depth * (r / radius) ** 2) for r in rs]
    outer = [(r, z - shell) for r, z in inner]
    # Closed profile: along the inside surface, over the rim, back along the outside.
    profile = [(0.0, floor + 0.002)] + outer[1:] + inner[::-1]
    dish = revolve(profile)
    # The feed's horn stays below the tray rim (inside the lattice envelope).
    feed_top = floor + 0.01 + depth - 0.01
    feed = trimesh.creation.cylinder(radius=0.012, height=feed_top - floor, sections=16)
    feed.apply_translation((0, 0, (feed_top + floor) / 2))
    horn = trimesh.creation.cylinder(radius=0.025, height=0.015, sections=16)
    horn.apply_translation((0, 0, feed_top + 0.0075))
    return [(dish, (235, 235, 238, 255)), (trimesh.util.concatenate([feed, horn]), (90, 90, 95, 255))]


def camera_lens() -> list[Part]:
    """Black lens barrel standing on the tray floor, a glass front and a silver bezel."""
    floor = H - RING_T - TRAY_DEPTH
    top = H - RING_T - 0.004
    barrel = trimesh.creation.cylinder(radius=0.09, height=top - floor, sections=SECTIONS)
    barrel.apply_translation((0, 0, (top + floor) / 2))
    glass = trimesh.creation.cylinder(radius=0.065, height=0.004, sections=SECTIONS)
    glass.apply_translation((0, 0, top + 0.002))
    bezel = revolve([(0.065, top), (0.095, top), (0.095, top + 0.003), (0.065, top + 0.003)])
    return [(barrel, (20, 20, 22, 255)), (glass, (40, 80, 140, 255)), (bezel, ALUMINIUM)]


def nozzle() -> list[Part]:
    """Bell nozzle (shell of revolution) whose exit faces +z, on a small combustion chamber."""
    floor = H - RING_T - TRAY_DEPTH
    exit_z = H - RING_T - 0.002
    zs = np.linspace(floor + 0.02, exit_z, 10)
    s = (zs - zs[0]) / (zs[-1] - zs[0])
    inner = [(0.035 + 0.125 * t**0.6, z) for t, z in zip(s, zs, strict=True)]
    outer = [(r + 0.008, z) for r, z in inner]
    bell = revolve(outer + inner[::-1])
    chamber = trimesh.creation.cylinder(radius=0.05, height=0.022, sections=SECTIONS)
    chamber.apply_translation((0, 0, floor + 0.011))
    return [(bell, (184, 115, 51, 255)), (chamber, (90, 85, 80, 255))]


FEATURES: dict[str, Callable[[], list[Part]]] = {
    "power": solar_panel,
    "communication": antenna_dish,
    "camera": camera_lens,
    "propulsion": nozzle,
}
MODULE_TYPES: tuple[str, ...] = (*PLAIN_TYPES, *FEATURES)


def module_parts(module_type: str) -> list[Part]:
    """All coloured parts of one module type (unknown types get the ``generic`` look)."""
    if module_type not in MODULE_TYPES:
        module_type = "generic"
    color = BODY_COLORS[module_type]
    feature = FEATURES.get(module_type)
    if feature is None:
        parts: list[Part] = [(box((BODY, BODY, BODY), (0, 0, 0)), color)]
        ring_faces = range(6)
    else:
        # The tray rim is the +z docking interface of a functional module; the feature fills it.
        parts = tray_body(color) + feature()
        ring_faces = (0, 1, 2, 3, 5)
    ring = docking_ring()
    rings = [ring.copy().apply_transform(face_transform(f)) for f in ring_faces]
    parts.append((trimesh.util.concatenate(rings), ALUMINIUM))
    return parts


def module_scene(module_type: str) -> trimesh.Scene:
    """A glTF-ready scene: parts of one colour merged into one mesh with one PBR material."""
    by_color: dict[Color, list[trimesh.Trimesh]] = {}
    for mesh, color in module_parts(module_type):
        by_color.setdefault(color, []).append(mesh)
    scene = trimesh.Scene()
    for n, (color, meshes) in enumerate(by_color.items()):
        mesh = trimesh.util.concatenate(meshes)
        metallic = 0.3 if color == ALUMINIUM else 0.05
        material = trimesh.visual.material.PBRMaterial(
            name=f"{module_type}_{n}", baseColorFactor=color, metallicFactor=metallic, roughnessFactor=0.6
        )
        mesh.visual = trimesh.visual.TextureVisuals(material=material)
        scene.add_geometry(mesh, geom_name=f"{module_type}_{n}")
    return scene


def write_bytes_atomic(path: Path, data: bytes) -> None:
    """Write via a temporary file in the same folder and rename, so no half-written file is left."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        # mkstemp creates the file private (0600); meshes are ordinary readable assets.
        os.fchmod(fd, 0o644)
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def mesh_path(module_type: str, out: Path = HERE) -> Path:
    """File of a module type's mesh (``generic`` for unknown types)."""
    return out / f"module_{module_type if module_type in MODULE_TYPES else 'generic'}.glb"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=HERE, help="output folder (default: next to this script)")
    args = parser.parse_args(argv)
    total = 0
    for module_type in MODULE_TYPES:
        data = module_scene(module_type).export(file_type="glb")
        path = mesh_path(module_type, args.out)
        write_bytes_atomic(path, data)
        total += len(data)
        print(f"wrote {path} ({len(data) / 1024:.1f} KiB)")
    print(f"total {total / 1024:.1f} KiB")


if __name__ == "__main__":
    main()
