"""Family ``furniture``: miniature furniture (slender legs, rails, slats, open space
under a top)."""

from __future__ import annotations

import math
from typing import Any

from daemon.sim.catalogue._shapes import ObjectSpec, box, cyl, union

FAMILY = "furniture"


def stool() -> Any:
    seat = cyl(0.045, 0.008, "y", (0, -0.041, 0))
    legs, rails = [], []
    corners = [(0.032 * math.cos(a), 0.032 * math.sin(a))
               for a in (math.pi / 4 + k * math.pi / 2 for k in range(4))]
    for x, z in corners:
        legs.append(cyl(0.004, 0.082, "y", (x, 0.004, z)))
    for k in range(4):
        (x0, z0), (x1, z1) = corners[k], corners[(k + 1) % 4]
        mid = ((x0 + x1) / 2, 0.012, (z0 + z1) / 2)
        axis = "x" if abs(z1 - z0) < 1e-9 else "z"
        rails.append(cyl(0.0028, math.dist((x0, z0), (x1, z1)), axis, mid))
    return union([seat, *legs, *rails])


def _legs(half_x: float, half_z: float, top_y: float, bottom_y: float,
          size: float) -> list[Any]:
    h = bottom_y - top_y
    return [box(size, h, size, (sx * half_x, (top_y + bottom_y) / 2, sz * half_z))
            for sx in (-1, 1) for sz in (-1, 1)]


def table() -> Any:
    """Rectangular table: 6 mm top, four square legs, aprons under the top."""
    top = box(0.10, 0.006, 0.065, (0, -0.032, 0))
    legs = _legs(0.043, 0.026, -0.031, 0.035, 0.006)
    aprons = [box(0.082, 0.01, 0.003, (0, -0.025, s * 0.026)) for s in (-1, 1)]
    aprons += [box(0.003, 0.01, 0.048, (s * 0.043, -0.025, 0)) for s in (-1, 1)]
    return union([top, *legs, *aprons])


def chair() -> Any:
    """Chair: seat, four legs, stretchers, a backrest of four slats under a top rail."""
    seat = box(0.05, 0.005, 0.05, (0, 0.0, 0))
    front = _legs(0.022, 0.022, 0.0, 0.05, 0.005)[1::2]  # +z side (front)
    back = [box(0.005, 0.10, 0.005, (sx * 0.022, 0.0, -0.022)) for sx in (-1, 1)]
    stretchers = [box(0.044, 0.004, 0.004, (0, 0.035, s * 0.022)) for s in (-1, 1)]
    top_rail = box(0.05, 0.008, 0.005, (0, -0.046, -0.022))
    slats = [box(0.004, 0.042, 0.003, (x, -0.023, -0.022))
             for x in (-0.0105, -0.0035, 0.0035, 0.0105)]
    return union([seat, *front, *back, *stretchers, top_rail, *slats])


def bench() -> Any:
    """Long bench: slatted seat on two trestles with arched cut-outs, one stretcher."""
    slats = [box(0.11, 0.005, 0.009, (0, -0.025, z)) for z in (-0.0125, 0.0, 0.0125)]
    battens = [box(0.006, 0.005, 0.036, (x, -0.021, 0)) for x in (-0.042, 0.042)]
    trestles = []
    for x in (-0.042, 0.042):
        plate = box(0.005, 0.047, 0.036, (x, 0.003, 0))
        arch = union([box(0.01, 0.016, 0.018, (x, 0.019, 0)),
                      cyl(0.009, 0.01, "x", (x, 0.011, 0))])
        trestles.append(plate - arch)
    stretcher = box(0.08, 0.006, 0.005, (0, -0.008, 0))
    return union([*slats, *battens, *trestles, stretcher])


OBJECTS = (
    (ObjectSpec("stool", FAMILY, "9 cm stool: seat disc, four 8 mm legs, 5.6 mm rails"),
     stool),
    (ObjectSpec("table", FAMILY, "10 x 6.5 cm table, 6.7 cm tall, four 6 mm legs, aprons"),
     table),
    (ObjectSpec("chair", FAMILY, "chair 10 cm tall: seat, four legs, stretchers, slatted "
                "backrest"), chair),
    (ObjectSpec("bench", FAMILY, "11 cm slatted bench on two arched trestles"), bench),
)
