"""The text on a video frame: the move in progress, the counts so far, the clock and the legend."""

from __future__ import annotations

from collections.abc import Mapping
from functools import cache

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from maniskill_recon.render.palette import RGB
from maniskill_recon.render.recorder import Context

PANEL_RGBA = (0, 0, 0, 150)


@cache
def _font(size: int) -> ImageFont.FreeTypeFont | ImageFont.ImageFont:
    return ImageFont.load_default(size=size)


def overlay_lines(
    ctx: Context, t: float, speedup: float, task_name: str, walking: str = "physical"
) -> list[str]:
    """The overlay's text for a frame at simulated time ``t`` (s)."""
    if ctx.moves_total == 0:  # one episode on its own (a task's clip), not a plan
        head = f"{task_name}: one episode"
    elif ctx.move < 0:
        head = f"{task_name}: before move 1/{ctx.moves_total}"
    elif ctx.phase == "done":
        head = f"{task_name}: {ctx.carries_done}/{ctx.moves_total} moves done"
    else:
        cell = "" if ctx.target_cell is None else " -> (" + ",".join(map(str, ctx.target_cell)) + ")"
        head = f"move {ctx.move + 1}/{ctx.moves_total}: module {ctx.module} ({ctx.module_type}){cell}"
    phase = {"walk": "walking", "carry": "carrying", "done": "finished"}.get(ctx.phase, ctx.phase)
    return [
        head,
        f"{phase}  |  carries {ctx.carries_done}  |  walking steps {ctx.walking_steps}",
        f"simulated {t:7.1f} s  |  {speedup:.1f}x real time  |  walks {walking}",
    ]


def draw_overlay(
    frame: np.ndarray, lines: list[str], legend: Mapping[str, RGB], ghost: bool = True
) -> np.ndarray:
    """``frame`` (H, W, 3 uint8) with ``lines`` top left and the type legend along the bottom
    (plus the ghost's swatch when ``ghost``), on translucent panels."""
    img = Image.fromarray(frame).convert("RGBA")
    layer = Image.new("RGBA", img.size, (0, 0, 0, 0))
    draw = ImageDraw.Draw(layer)
    w, h = img.size
    size = max(11, h // 34)
    font, pad = _font(size), max(4, size // 3)
    line_h = size + pad // 2
    width = max(draw.textlength(s, font=font) for s in lines) + 2 * pad
    draw.rectangle([0, 0, width, len(lines) * line_h + pad], fill=PANEL_RGBA)
    for k, s in enumerate(lines):
        draw.text((pad, pad // 2 + k * line_h), s, font=font, fill=(255, 255, 255, 255))
    items = [(name, (*rgb, 255)) for name, rgb in legend.items()]
    if ghost:
        items.append(("target cell", (50, 240, 75, 110)))
    small = _font(max(10, size - 2))
    box = size - 2
    rows: list[list[tuple[str, tuple[int, int, int, int], float]]] = [[]]
    x = pad
    for name, rgba in items:  # wrapped into as many rows as the width needs
        item_w = box + pad // 2 + draw.textlength(name, font=small) + pad * 2
        if rows[-1] and x + item_w > w:
            rows.append([])
            x = pad
        rows[-1].append((name, rgba, x))
        x += item_w
    top = h - len(rows) * line_h - pad
    draw.rectangle([0, top - pad // 2, w, h], fill=PANEL_RGBA)
    for r, row in enumerate(rows):
        y = top + r * line_h
        for name, rgba, x0 in row:
            draw.rectangle([x0, y + 1, x0 + box, y + 1 + box], fill=rgba, outline=(255, 255, 255, 200))
            draw.text((x0 + box + pad // 2, y), name, font=small, fill=(235, 235, 235, 255))
    return np.asarray(Image.alpha_composite(img, layer).convert("RGB"))
