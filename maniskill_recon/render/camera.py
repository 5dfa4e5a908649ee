"""One fixed camera that keeps a set of points in view: the framing of a whole run.

Poses follow SAPIEN's camera convention: x forward, y left, z up (``look_at``).
"""

from __future__ import annotations

import math

import numpy as np

#: The default viewing direction (from the scene towards the eye): oblique and from above, so that
#: the three visible faces of a cube differ in shading.
DEFAULT_SIDE = (1.2, -0.9, 0.8)


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray | None = None) -> np.ndarray:
    """4x4 camera pose at ``eye`` looking at ``target`` (x forward, y left, z up)."""
    forward = np.asarray(target, dtype=float) - np.asarray(eye, dtype=float)
    forward /= np.linalg.norm(forward)
    up = np.array([0.0, 0.0, 1.0]) if up is None else np.asarray(up, dtype=float)
    if abs(float(forward @ up)) > 0.999:  # looking straight along "up": any other up will do
        up = np.array([0.0, 1.0, 0.0])
    left = np.cross(up, forward)
    left /= np.linalg.norm(left)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = forward, left, np.cross(forward, left), eye
    return T


def fit_camera(
    points: np.ndarray,
    fov_y: float,
    aspect: float = 1.0,
    side: tuple[float, float, float] = DEFAULT_SIDE,
    margin: float = 0.08,
    margin_y: float = 0.15,
) -> np.ndarray:
    """The pose of a camera looking along ``-side`` at the centre of ``points`` (``(n, 3)``), as
    close as it can be with every point inside the picture and ``margin`` (a fraction of the
    half-width; ``margin_y`` of the half-height, where the overlay's text and legend go) to spare
    on each side. ``fov_y``: vertical field of view (rad); ``aspect``:
    width / height."""
    pts = np.asarray(points, dtype=float).reshape(-1, 3)
    centre = (pts.min(axis=0) + pts.max(axis=0)) / 2.0
    direction = np.asarray(side, dtype=float) / np.linalg.norm(side)
    axes = look_at(centre + direction, centre)[:3, :3]
    rel = (pts - centre) @ axes  # forward, left, up offsets from the centre
    # aim at the middle of the points' spread across the view, not of their 3-D box: an arm that
    # reaches out to one side then does not leave the other side empty
    shift = (rel[:, 1:].max(axis=0) + rel[:, 1:].min(axis=0)) / 2.0
    centre = centre + axes[:, 1:] @ shift
    rel = (pts - centre) @ axes
    tan_y = math.tan(fov_y / 2.0) * (1.0 - margin_y)
    tan_x = math.tan(fov_y / 2.0) * aspect * (1.0 - margin)
    # a point at lateral offset s and depth offset f is inside when |s| <= tan * (D + f)
    need = np.maximum(np.abs(rel[:, 1]) / tan_x, np.abs(rel[:, 2]) / tan_y) - rel[:, 0]
    distance = max(float(need.max()), float(np.abs(rel).max()) + 0.1)  # never inside the scene
    return look_at(centre + direction * distance, centre)


#: Viewing directions :func:`best_side` tries: 12 azimuths at 3 elevations (never from straight
#: above or below, where cubes lose their depth).
SIDES = tuple(
    (math.cos(a) * math.cos(e), math.sin(a) * math.cos(e), math.sin(e))
    for e in (math.radians(20.0), math.radians(35.0), math.radians(50.0))
    for a in np.linspace(0.0, 2.0 * math.pi, 12, endpoint=False)
)


def best_side(points: np.ndarray, fov_y: float, aspect: float = 1.0) -> tuple[float, float, float]:
    """Of :data:`SIDES`, the direction from which the fitted camera (:func:`fit_camera`) comes
    closest to ``points``: where they fill the picture best."""

    def distance(side: tuple[float, float, float]) -> float:
        pose = fit_camera(points, fov_y, aspect, side)
        centre = (np.asarray(points).min(axis=0) + np.asarray(points).max(axis=0)) / 2.0
        return float(np.linalg.norm(pose[:3, 3] - centre))

    return min(SIDES, key=distance)


def project(pose: np.ndarray, points: np.ndarray, fov_y: float, width: int, height: int) -> np.ndarray:
    """Pixel coordinates (``(n, 2)``, x right, y down) of world ``points`` seen by the camera at
    ``pose``; points behind the camera give NaN."""
    rel = (np.asarray(points, dtype=float).reshape(-1, 3) - pose[:3, 3]) @ pose[:3, :3]
    f = (height / 2.0) / math.tan(fov_y / 2.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        x = width / 2.0 - f * rel[:, 1] / rel[:, 0]
        y = height / 2.0 - f * rel[:, 2] / rel[:, 0]
    out = np.stack([x, y], axis=1)
    out[rel[:, 0] <= 0] = np.nan
    return out
