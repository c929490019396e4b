"""Family ``frame``: flat open frames (large through-openings in a thin part)."""

from __future__ import annotations

from typing import Any

from daemon.sim.catalogue._shapes import ObjectSpec, box, cyl, strut, union

FAMILY = "frame"


def window() -> Any:
    frame = box(0.09, 0.09, 0.012)
    panes = [box(0.034, 0.034, 0.02, (sx * 0.0215, sy * 0.0215, 0))
             for sx in (-1, 1) for sy in (-1, 1)]
    cut = frame - union(panes)
    knob = cyl(0.005, 0.01, "z", (0.037, 0, 0.011))
    return cut + knob


def picture_frame() -> Any:
    """Picture frame with a stepped rebate at the back and a prop to stand on."""
    outer = box(0.085, 0.11, 0.012)
    opening = box(0.055, 0.08, 0.03)
    rebate = box(0.063, 0.088, 0.006, (0, 0, -0.0045))
    prop = strut((0, -0.048, -0.004), (0, 0.05, -0.04), 0.003)
    return union([outer - union([opening, rebate]), prop])


def ladder() -> Any:
    """Ladder: two 11 cm rails, six round rungs."""
    rails = [box(0.006, 0.11, 0.008, (x, 0, 0)) for x in (-0.022, 0.022)]
    rungs = [cyl(0.0025, 0.05, "x", (0, y, 0)) for y in (-0.045, -0.027, -0.009, 0.009,
                                                         0.027, 0.045)]
    return union([*rails, *rungs])


def grille() -> Any:
    """Vent grille: a 9 cm square plate with seven parallel slots and four screw holes."""
    plate = box(0.09, 0.09, 0.005)
    slots = [box(0.06, 0.005, 0.02, (0, y, 0)) for y in (-0.027, -0.018, -0.009, 0.0,
                                                          0.009, 0.018, 0.027)]
    holes = [cyl(0.002, 0.02, "z", (sx * 0.038, sy * 0.038, 0))
             for sx in (-1, 1) for sy in (-1, 1)]
    rim = box(0.09, 0.09, 0.009, (0, 0, -0.002)) - box(0.082, 0.082, 0.02)
    return union([plate, rim]) - union([*slots, *holes])


OBJECTS = (
    (ObjectSpec("window", FAMILY, "9 cm window frame with four panes and a knob"), window),
    (ObjectSpec("picture_frame", FAMILY, "8.5 x 11 cm picture frame, rebated, with a prop"),
     picture_frame),
    (ObjectSpec("ladder", FAMILY, "11 cm ladder, two rails and six 5 mm rungs"), ladder),
    (ObjectSpec("grille", FAMILY, "9 cm vent grille, seven slots, rim, four screw holes"),
     grille),
)
