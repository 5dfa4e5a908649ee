"""Every contact of a control step, by class, with its impulse; expected ones apart.

Classes (the names the execution report uses under ``contacts.``):

* ``carried_structure``: the carried module against a structure module;
* ``carried_arm``: the carried module against a link of the arm (link4, whose tube's end reaches
  through foot_b's plate into the module it holds, and the foot plates are not simulated against
  it: see ``SpacecraftStructureEnv``'s collision groups);
* ``link_structure``: a link (link1..link4) against a structure module;
* ``foot_structure``: a foot plate against a structure module;
* ``link_link``: two parts of the arm against each other.

**Expected** contacts are the ones the design makes: a foot plate on the face it stands on or is
docking onto (the caller names those modules per foot), and the carried module sliding along its
neighbours while it is on the retreat or dock line (``carried_window``: the caller says when).
Everything else is unexpected; a step counts when any contact point of the class carries a
non-zero impulse. On a free-floating structure every module is part of one body (:data:`BUS`);
its contacts are named by the module the contact point lies on.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Collection, Mapping
from typing import Any

import numpy as np

CLASSES = ("carried_structure", "carried_arm", "link_structure", "foot_structure", "link_link")
FEET = ("foot_a", "foot_b")
_PREFIX = re.compile(r"^scene-\d+_")


def body_name(name: str) -> str:
    """An actor's or link's name without ManiSkill's sub-scene prefix (``scene-0_module_3``)."""
    return _PREFIX.sub("", name)


def _is_module(name: str) -> bool:
    return re.fullmatch(r"module_\d+", name) is not None


def classify(a: str, b: str, carried: str | None) -> str:
    """The class of a contact between bodies named ``a`` and ``b`` (prefix-free)."""
    if carried in (a, b):
        other = b if a == carried else a
        return "carried_structure" if _is_module(other) else "carried_arm"
    ma, mb = _is_module(a), _is_module(b)
    if ma and mb:
        raise ValueError(f"contact between two structure modules {a}, {b} (they are kinematic)")
    if ma or mb:
        part = b if ma else a
        return "foot_structure" if part in FEET else "link_structure"
    return "link_link"


#: The body name of a free-floating structure (one rigid body of all its modules).
BUS = "bus"


def step_contacts(
    scene: Any,
    carried: str | None = None,
    carried_window: bool = False,
    feet_on: Mapping[str, Collection[str]] | None = None,
    module_at: Callable[[np.ndarray], str] | None = None,
    unexpected: list[dict[str, Any]] | None = None,
) -> dict[str, tuple[float, float]]:
    """``{class: (largest expected impulse, largest unexpected impulse)}`` of this step's contacts
    in ``scene`` (a ManiSkill scene). ``carried``: the carried module's name; ``carried_window``:
    whether its contacts with the structure are expected now; ``feet_on``: per foot, the modules
    it may touch now (the face it stands on or docks onto); ``module_at``: for a free-floating
    structure (a body named :data:`BUS`), the module a contact point (world) lies on;
    ``unexpected``: when given, each unexpected contact is appended to it (class, bodies, impulse,
    deepest penetration in mm, world point), to say in a failure what touched what."""
    feet_on = feet_on or {}
    out = {c: (0.0, 0.0) for c in CLASSES}
    for contact in scene.px.get_contacts():
        impulse = max((float(np.linalg.norm(p.impulse)) for p in contact.points), default=0.0)
        if impulse <= 0.0:
            continue
        a, b = (body_name(body.entity.name) for body in contact.bodies)
        if BUS in (a, b):
            if module_at is None:
                raise ValueError("a contact with the free bus needs module_at to name its module")
            hit = module_at(np.asarray(contact.points[0].position, dtype=float))
            a, b = (hit if a == BUS else a), (hit if b == BUS else b)
        cls = classify(a, b, carried)
        if cls == "carried_structure":
            expected = carried_window
        elif cls == "foot_structure":
            foot, module = (a, b) if a in FEET else (b, a)
            expected = module in feet_on.get(foot, ())
        else:
            expected = False
        e, u = out[cls]
        out[cls] = (max(e, impulse), u) if expected else (e, max(u, impulse))
        if not expected and unexpected is not None:
            deepest = min(contact.points, key=lambda p: float(p.separation))
            unexpected.append(
                dict(
                    contact=cls,
                    bodies=sorted((a, b)),
                    impulse=impulse,
                    depth_mm=max(0.0, -float(deepest.separation) * 1e3),
                    point=[float(x) for x in deepest.position],
                )
            )
    return out


def new_tally() -> dict[str, dict[str, float]]:
    """Per class: ``steps`` and ``max_impulse`` of unexpected contacts, ``expected_steps`` and
    ``expected_max_impulse`` of expected ones."""
    return {c: dict(steps=0, max_impulse=0.0, expected_steps=0, expected_max_impulse=0.0) for c in CLASSES}


def add(tally: dict[str, dict[str, float]], step: dict[str, tuple[float, float]]) -> None:
    """Add one step's :func:`step_contacts` to a tally, in place."""
    for cls, (e, u) in step.items():
        t = tally[cls]
        if u > 0.0:
            t["steps"] += 1
            t["max_impulse"] = max(t["max_impulse"], u)
        if e > 0.0:
            t["expected_steps"] += 1
            t["expected_max_impulse"] = max(t["expected_max_impulse"], e)


def merge(tallies: list[dict[str, dict[str, float]]]) -> dict[str, dict[str, float]]:
    """The sum (steps) and maximum (impulses) of several tallies."""
    out = new_tally()
    for tally in tallies:
        for cls, t in tally.items():
            o = out[cls]
            for k in ("steps", "expected_steps"):
                o[k] += t[k]
            for k in ("max_impulse", "expected_max_impulse"):
                o[k] = max(o[k], t[k])
    return out


def unexpected_steps(tally: dict[str, dict[str, float]]) -> int:
    """Control steps with an unexpected contact, summed over the classes."""
    return int(sum(t["steps"] for t in tally.values()))
