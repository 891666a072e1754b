"""The planar scene as a ``foxglove.SceneUpdate`` (JSON form): table line, hole (corner, walls,
bottom) and the peg outline at the tip pose, drawn from property values (docs/model.md).

Pure geometry: property values in (m, slope), a dict out that Foxglove's 3D panel draws
(frame ``world``, the model's plane at z = 0, metres). Parts whose properties are not known
yet are left out, so the drawing grows as the estimates arrive.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

#: The SceneUpdate's frame (the world frame W of docs/model.md).
FRAME = "world"
_TABLE = {"r": 0.55, "g": 0.55, "b": 0.55, "a": 1.0}
_HOLE = {"r": 0.85, "g": 0.33, "b": 0.1, "a": 1.0}
_PEG = {"r": 0.12, "g": 0.47, "b": 0.71, "a": 1.0}
_TIP = {"r": 0.1, "g": 0.1, "b": 0.1, "a": 1.0}
#: extra length (m) of the table line beyond the drawn parts
MARGIN = 0.05


def _time(stamp_ns: int) -> dict[str, int]:
    return {"sec": stamp_ns // 1_000_000_000, "nsec": stamp_ns % 1_000_000_000}


def _pt(x: float, y: float) -> dict[str, float]:
    return {"x": x, "y": y, "z": 0.0}


def _line(points: list[tuple[float, float]], color: dict[str, float], loop: bool) -> dict:
    return {
        "type": 1 if loop else 0,  # LINE_LOOP / LINE_STRIP
        "pose": {
            "position": {"x": 0.0, "y": 0.0, "z": 0.0},
            "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
        },
        "thickness": 2.0,
        "scale_invariant": True,
        "points": [_pt(x, y) for x, y in points],
        "color": color,
        "colors": [],
        "indices": [],
    }


def _entity(eid: str, stamp_ns: int, **parts: list[dict[str, Any]]) -> dict[str, Any]:
    entity: dict[str, Any] = {
        "timestamp": _time(stamp_ns),
        "frame_id": FRAME,
        "id": eid,
        "lifetime": {"sec": 0, "nsec": 0},
        "frame_locked": False,
        "metadata": [],
    }
    for kind in ("arrows", "cubes", "spheres", "cylinders", "lines", "triangles", "texts"):
        entity[kind] = parts.get(kind, [])
    entity["models"] = []
    return entity


def peg_outline(w: float, length: float, x: float, y: float, theta: float) -> list:
    """The peg's corners in W (m): x_T ∈ [−w/2, w/2], y_T ∈ [−L, 0] rotated by θ about the
    tip (docs/model.md, frames)."""
    c, s = math.cos(theta), math.sin(theta)
    corners = [(-w / 2, 0.0), (w / 2, 0.0), (w / 2, -length), (-w / 2, -length)]
    return [(x + px * c - py * s, y + px * s + py * c) for px, py in corners]


def hole_outline(p: Mapping[str, float]) -> list[tuple[float, float]]:
    """Left wall top H_l, its bottom, the right wall's bottom and top H_r (m): the right wall
    ``x + M y = ρ`` meets the table at H_r; the bottom lies D below the surface."""
    m, b = p["table_slope"], p["table_offset"]
    al, be, rho, d = p["hole_corner_x"], p["hole_corner_y"], p["hole_right_wall"], p["hole_depth"]
    k = math.sqrt(1 + m * m)
    nx, ny = -m / k, 1 / k  # the table's upward normal
    xr = (rho - m * b) / (1 + m * m)
    yr = m * xr + b
    return [(al, be), (al - d * nx, be - d * ny), (xr - d * nx, yr - d * ny), (xr, yr)]


def scene_update(
    props: Mapping[str, float], pose: tuple[float, float, float] | None, stamp_ns: int
) -> dict[str, Any]:
    """A ``foxglove.SceneUpdate`` of what ``props`` (property key → value, SI) determine,
    with the peg at ``pose`` = (X, Y, θ) of the tip (m, rad) when given."""
    entities: list[dict[str, Any]] = []
    xs = [pose[0]] if pose is not None else []
    hole: list[tuple[float, float]] = []
    needed = ("table_slope", "table_offset", "hole_corner_x", "hole_corner_y")
    if all(k in props for k in (*needed, "hole_right_wall", "hole_depth")):
        hole = hole_outline(props)
        entities.append(_entity("hole", stamp_ns, lines=[_line(hole, _HOLE, loop=False)]))
        xs += [hole[0][0], hole[-1][0]]
    elif "hole_corner_x" in props and "hole_corner_y" in props:
        corner = {"position": {"x": props["hole_corner_x"], "y": props["hole_corner_y"], "z": 0.0}}
        sphere = {
            "pose": {**corner, "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}},
            "size": {"x": 0.003, "y": 0.003, "z": 0.003},
            "color": _HOLE,
        }
        entities.append(_entity("hole", stamp_ns, spheres=[sphere]))
        xs.append(props["hole_corner_x"])
    if "table_slope" in props and "table_offset" in props:
        m, b = props["table_slope"], props["table_offset"]
        x0 = (min(xs) if xs else 0.0) - MARGIN
        x1 = (max(xs) if xs else 0.0) + MARGIN
        if hole:  # the table surface with the hole cut out of it
            parts = [_line([(x0, m * x0 + b), hole[0]], _TABLE, loop=False)]
            parts.append(_line([hole[-1], (x1, m * x1 + b)], _TABLE, loop=False))
        else:
            parts = [_line([(x0, m * x0 + b), (x1, m * x1 + b)], _TABLE, loop=False)]
        entities.append(_entity("table", stamp_ns, lines=parts))
    if pose is not None:
        x, y, theta = pose
        tip = {
            "pose": {
                "position": {"x": x, "y": y, "z": 0.0},
                "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
            },
            "size": {"x": 0.002, "y": 0.002, "z": 0.002},
            "color": _TIP,
        }
        lines = []
        if "peg_width" in props and "peg_length" in props:
            outline = peg_outline(props["peg_width"], props["peg_length"], x, y, theta)
            lines.append(_line(outline, _PEG, loop=True))
        entities.append(_entity("peg", stamp_ns, lines=lines, spheres=[tip]))
    return {"deletions": [], "entities": entities}
