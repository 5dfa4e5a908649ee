"""One colour per module type, shared by the video, its legend and the figures."""

from __future__ import annotations

from collections.abc import Iterable

RGB = tuple[int, int, int]

#: Distinct hues (the anchor gold, the functional types saturated, the passive ones muted) so that
#: a type reads from any angle, whatever feature face is hidden.
TYPE_COLORS: dict[str, RGB] = {
    "core": (222, 170, 40),
    "power": (40, 100, 220),
    "communication": (30, 190, 200),
    "camera": (150, 70, 200),
    "propulsion": (215, 60, 45),
    "battery": (60, 170, 70),
    "structure": (150, 150, 158),
}
#: Types outside the table get these, in order of first appearance (then grey).
EXTRA_COLORS: tuple[RGB, ...] = ((240, 120, 190), (130, 90, 50), (190, 200, 60), (80, 80, 90))
#: The ghost of the current move's target cell.
GHOST_RGBA = (0.2, 0.95, 0.3, 0.35)


def palette(types: Iterable[str]) -> dict[str, RGB]:
    """The colour of every type in ``types`` (sorted by name): the table's, else the extras."""
    out: dict[str, RGB] = {}
    extra = iter(EXTRA_COLORS)
    for t in sorted(set(types)):
        out[t] = TYPE_COLORS.get(t) or next(extra, (110, 110, 110))
    return out


def unit(rgb: RGB, alpha: float = 1.0) -> tuple[float, float, float, float]:
    """``rgb`` (0-255) as the 0-1 RGBA a renderer takes."""
    return (rgb[0] / 255.0, rgb[1] / 255.0, rgb[2] / 255.0, alpha)
