"""Property keys, subtask and contact names, and the true geometry (docs/model.md).

All values are SI: metres, radians (slopes are dimensionless).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from enum import Enum

from propid.core.errors import ConfigError

#: Property keys used everywhere (messages, results, reports), in SI units.
PROPERTY_KEYS: tuple[str, ...] = (
    "peg_width",
    "peg_length",
    "table_slope",
    "table_offset",
    "hole_corner_x",
    "hole_corner_y",
    "hole_right_wall",
    "hole_width",
    "hole_depth",
)

#: Properties of the rig itself, identified by the joint refinement (core/ident/refine.py):
#: the remote arm's compliance (m/N) and angular compliance (rad/(N·m)), and the table's
#: Coulomb friction coefficient (dimensionless).
RIG_KEYS: tuple[str, ...] = ("arm_compliance", "arm_angular_compliance", "table_friction")

#: Properties in metres (all but the slope).
LENGTH_KEYS: tuple[str, ...] = tuple(k for k in PROPERTY_KEYS if k != "table_slope")


class Contact(str, Enum):  # noqa: UP042 - str() and format() behaviour kept as is
    """Primary contacts of the planar peg-in-hole (docs/model.md, 'Primary contacts')."""

    CORNER_ON_TABLE = "corner_on_table"
    HOLE_CORNER_ON_PEG_SIDE = "hole_corner_on_peg_side"
    PEG_CORNER_ON_RIGHT_WALL = "peg_corner_on_right_wall"
    PEG_CORNER_ON_BOTTOM = "peg_corner_on_bottom"
    PEG_SIDE_ON_RIGHT_WALL = "peg_side_on_right_wall"


#: The seven subtasks of docs/model.md's task decomposition, numbered 1..7 in this order.
SUBTASKS: tuple[str, ...] = (
    "carry",
    "slide",
    "insert_one",
    "insert_two",
    "seat",
    "complete",
    "release",
)


@dataclass(frozen=True)
class Geometry:
    """True (or estimated) peg-and-hole geometry, SI units (docs/model.md 'Geometry').

    The hole width is derived: W_h = (ρ − α − M β)/√(1+M²).
    """

    peg_width: float = 0.0127
    peg_length: float = 0.0525
    table_slope: float = 0.0
    table_offset: float = -0.080
    hole_corner_x: float = 0.053
    hole_corner_y: float = -0.080
    hole_right_wall: float = 0.080
    hole_depth: float = 0.025

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ConfigError(f"geometry.{f.name}", "a finite number (SI units)", v)
        if self.peg_width <= 0 or self.peg_length <= 0 or self.hole_depth <= 0:
            raise ConfigError("geometry", "positive peg_width, peg_length, hole_depth", self)
        if self.hole_width <= self.peg_width:
            raise ConfigError(
                "geometry.hole_right_wall",
                f"a hole wider than the peg ({self.peg_width} m)",
                self.hole_width,
            )

    @property
    def hole_width(self) -> float:
        """W_h = (ρ − α − M β)/√(1+M²), metres (docs/model.md)."""
        m = self.table_slope
        return (self.hole_right_wall - self.hole_corner_x - m * self.hole_corner_y) / math.sqrt(
            1.0 + m * m
        )

    def as_properties(self) -> dict[str, float]:
        """All nine property keys with their values (SI)."""
        d = asdict(self)
        d["hole_width"] = self.hole_width
        return {k: float(d[k]) for k in PROPERTY_KEYS}

    @classmethod
    def from_mapping(cls, data: dict[str, float]) -> Geometry:
        """Build from a mapping of field names (hole_width, if present, is ignored)."""
        names = {f.name for f in fields(cls)}
        unknown = set(data) - names - {"hole_width"}
        if unknown:
            raise ConfigError("geometry", f"keys among {sorted(names)}", sorted(unknown))
        return cls(**{k: float(v) for k, v in data.items() if k in names})


#: The paper's Table 1 rig (docs/model.md 'Reference geometry'); D is not given, 25 mm is used.
REFERENCE_GEOMETRY = Geometry()
