#!/usr/bin/env python3
"""Generate ``walker5.urdf``: the symmetric 5-DOF R-P-P-P-R walking arm.

Usage::

    python assets/robots/walker5/make_walker5.py [--out PATH]

Pure standard-library Python. Geometry and limits come from
``maniskill_recon/kinematics/constants.py``, loaded by file path so that generating the asset
does not import the package (and its heavy dependencies). The file is written atomically
(temporary file in the same directory, then ``os.replace``) so a concurrent reader never sees a
half-written URDF.

Frame conventions (must match ``maniskill_recon/kinematics/closed_form.py``):

* ``foot_a`` (root) / ``foot_b``: origin at the centre of the docking surface, z from the plate
  into the arm. The plate occupies ``0 <= z <= thickness`` of its foot frame.
* ``j1``: roll about foot_a z at foot_a's origin. ``j2..j4``: pitch about local +y, one link length
  apart along local +z. ``j5``: roll one link length further; its joint frame is turned by
  ``rpy = (pi, 0, 0)`` so that foot_b's z points back into the arm, and its axis is ``0 0 -1`` in
  that frame, i.e. it points along the arm from j4 to foot_b. This makes
  ``fk(q)^-1 == fk(q[::-1])``.
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import os
import tempfile
from pathlib import Path
from types import ModuleType

HERE = Path(__file__).resolve().parent
REPO_ROOT = HERE.parents[2]
CONSTANTS_PATH = REPO_ROOT / "maniskill_recon" / "kinematics" / "constants.py"
DEFAULT_OUT = HERE / "walker5.urdf"

#: Pitch-joint hubs (cylinders along y) slightly wider than the tubes; tubes stop short of them.
HUB_RADIUS_SCALE = 1.0
TUBE_END_CLEARANCE_SCALE = 1.05


def load_constants() -> ModuleType:
    """Import constants.py by path (no package import, no numpy)."""
    spec = importlib.util.spec_from_file_location("walker5_constants", CONSTANTS_PATH)
    if spec is None or spec.loader is None:
        raise ImportError(f"cannot load {CONSTANTS_PATH}")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def fmt(*values: float) -> str:
    """Shortest round-trip decimal form: the URDF holds exactly the constants' float values."""
    return " ".join(repr(float(v)) for v in values)


def inertial(mass: float, com_z: float, ixx: float, iyy: float, izz: float) -> str:
    return (
        "    <inertial>\n"
        f'      <origin xyz="{fmt(0.0, 0.0, com_z)}" rpy="0 0 0"/>\n'
        f'      <mass value="{fmt(mass)}"/>\n'
        f'      <inertia ixx="{fmt(ixx)}" ixy="0" ixz="0" iyy="{fmt(iyy)}" iyz="0" izz="{fmt(izz)}"/>\n'
        "    </inertial>\n"
    )


def shape(
    kind: str,
    geometry: str,
    xyz: tuple[float, float, float],
    rpy: tuple[float, float, float],
    name: str,
    material: str | None = None,
) -> str:
    """One <visual> or <collision> element."""
    mat = f'      <material name="{material}"/>\n' if material else ""
    return (
        f'    <{kind} name="{name}">\n'
        f'      <origin xyz="{fmt(*xyz)}" rpy="{fmt(*rpy)}"/>\n'
        f"      <geometry>{geometry}</geometry>\n"
        f"{mat}"
        f"    </{kind}>\n"
    )


def both(
    geometry: str, xyz: tuple[float, float, float], rpy: tuple[float, float, float], name: str, material: str
) -> str:
    """Visual and identical collision shape (the arm is simple enough for exact collisions)."""
    return shape("visual", geometry, xyz, rpy, name, material) + shape("collision", geometry, xyz, rpy, name)


def cylinder(radius: float, length: float) -> str:
    return f'<cylinder radius="{fmt(radius)}" length="{fmt(length)}"/>'


def box(sx: float, sy: float, sz: float) -> str:
    return f'<box size="{fmt(sx, sy, sz)}"/>'


def foot_link(name: str, c: ModuleType) -> str:
    sx, sy, sz = c.FOOT_PLATE_SIZE_M
    m = c.FOOT_MASS_KG
    body = both(box(sx, sy, sz), (0.0, 0.0, sz / 2), (0.0, 0.0, 0.0), f"{name}_plate", "plate")
    inert = inertial(m, sz / 2, m * (sy**2 + sz**2) / 12, m * (sx**2 + sz**2) / 12, m * (sx**2 + sy**2) / 12)
    return f'  <link name="{name}">\n{inert}{body}  </link>\n'


def arm_link(index: int, c: ModuleType) -> str:
    """Tube along local +z from the joint at the origin to the next joint, plus a pitch hub."""
    a = c.LINK_LENGTHS_M[index - 1]
    r = c.LINK_RADIUS_M
    plate = c.FOOT_PLATE_SIZE_M[2]
    hub_r, hub_len = HUB_RADIUS_SCALE * r, c.HUB_LENGTH_M
    # Tube ends: clear of the foot plates at the roll ends, clear of the hubs at the pitch ends.
    start = plate + c.PLATE_GAP_M if index == 1 else TUBE_END_CLEARANCE_SCALE * hub_r
    end = a - (plate + c.PLATE_GAP_M) if index == 4 else a - TUBE_END_CLEARANCE_SCALE * hub_r
    body = both(
        cylinder(r, end - start), (0.0, 0.0, (start + end) / 2), (0.0, 0.0, 0.0), f"link{index}_tube", "tube"
    )
    if index >= 2:  # child of a pitch joint: carries that joint's hub, axis along y
        body += both(
            cylinder(hub_r, hub_len), (0.0, 0.0, 0.0), (math.pi / 2, 0.0, 0.0), f"link{index}_hub", "hub"
        )
    # Mass lumped as a uniform rod over the full joint-to-joint length (hub/actuator mass included).
    m = c.LINK_LINEAR_DENSITY_KG_M * a
    ixx = m * (3 * r**2 + a**2) / 12
    inert = inertial(m, a / 2, ixx, ixx, m * r**2 / 2)
    return f'  <link name="link{index}">\n{inert}{body}  </link>\n'


def joint(
    index: int,
    parent: str,
    child: str,
    xyz: tuple[float, float, float],
    rpy: tuple[float, float, float],
    axis: tuple[float, float, float],
    c: ModuleType,
) -> str:
    lo, hi = c.JOINT_LIMITS_RAD[index - 1]
    return (
        f'  <joint name="j{index}" type="revolute">\n'
        f'    <parent link="{parent}"/>\n'
        f'    <child link="{child}"/>\n'
        f'    <origin xyz="{fmt(*xyz)}" rpy="{fmt(*rpy)}"/>\n'
        f'    <axis xyz="{fmt(*axis)}"/>\n'
        f'    <limit lower="{fmt(lo)}" upper="{fmt(hi)}" effort="{fmt(c.JOINT_EFFORT_NM[index - 1])}"'
        f' velocity="{fmt(c.JOINT_VELOCITY_RAD_S[index - 1])}"/>\n'
        '    <dynamics damping="1.0" friction="0.0"/>\n'
        "  </joint>\n"
    )


def build_urdf(c: ModuleType) -> str:
    """The complete URDF text."""
    a1, a2, a3, a4 = c.LINK_LENGTHS_M
    parts = [
        '<?xml version="1.0"?>\n',
        "<!-- GENERATED by assets/robots/walker5/make_walker5.py; edit the generator, not this file. -->\n",
        '<robot name="walker5">\n',
        '  <material name="plate"><color rgba="0.75 0.75 0.78 1"/></material>\n',
        '  <material name="tube"><color rgba="0.15 0.15 0.17 1"/></material>\n',
        '  <material name="hub"><color rgba="0.85 0.45 0.10 1"/></material>\n',
        foot_link("foot_a", c),
        *(arm_link(i, c) for i in range(1, 5)),
        foot_link("foot_b", c),
        joint(1, "foot_a", "link1", (0, 0, 0), (0, 0, 0), (0, 0, 1), c),
        joint(2, "link1", "link2", (0, 0, a1), (0, 0, 0), (0, 1, 0), c),
        joint(3, "link2", "link3", (0, 0, a2), (0, 0, 0), (0, 1, 0), c),
        joint(4, "link3", "link4", (0, 0, a3), (0, 0, 0), (0, 1, 0), c),
        # Flip foot_b so its z points back into the arm; axis -z there == +z of link4 (along the arm).
        joint(5, "link4", "foot_b", (0, 0, a4), (math.pi, 0, 0), (0, 0, -1), c),
        "</robot>\n",
    ]
    return "".join(parts)


def write_atomic(path: Path, text: str) -> None:
    """Write via a temp file in the same directory + rename, so readers see old or new, never half."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="output URDF path")
    args = parser.parse_args(argv)
    write_atomic(args.out, build_urdf(load_constants()))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
