"""Family ``perforated``: solids pierced by through-holes in several directions."""

from __future__ import annotations

from typing import Any

from daemon.sim.catalogue._shapes import ObjectSpec, box, cyl, union

FAMILY = "perforated"


def perforated_cube() -> Any:
    cube = box(0.06, 0.06, 0.06)
    holes = [cyl(0.011, 0.08, "z"), cyl(0.011, 0.08, "x")]
    holes += [cyl(0.005, 0.08, "y", (sx * 0.018, 0, sz * 0.018))
              for sx in (-1, 1) for sz in (-1, 1)]
    return cube - union(holes)


def perforated_cylinder() -> Any:
    """Upright cylinder, a blind axial bore from below, three levels of crossed radial
    bores."""
    body = cyl(0.032, 0.085, "y")
    holes = [cyl(0.010, 0.08, "y", (0, 0.0075, 0))]  # stops 10 mm below the top
    for k, y in enumerate((-0.026, 0.0, 0.026)):
        axis = "x" if k % 2 == 0 else "z"
        holes.append(cyl(0.0055, 0.08, axis, (0, y, 0)))
    holes.append(cyl(0.004, 0.08, "z", (0, -0.026, 0)))
    return body - union(holes)


def hole_plate() -> Any:
    """10 x 7 cm plate, 8 mm thick, a 4 x 3 pattern of holes and two larger bores."""
    plate = box(0.10, 0.07, 0.008)
    holes = [cyl(0.004, 0.02, "z", (x, y, 0))
             for x in (-0.039, -0.013, 0.013, 0.039) for y in (-0.025, 0.0, 0.025)
             if not (abs(x) < 0.02 and y == 0.0)]
    holes += [cyl(0.009, 0.02, "z", (x, 0, 0)) for x in (-0.013, 0.013)]
    return plate - union(holes)


def cross_bored_block() -> Any:
    """8 x 5 x 5 cm block bored along all three axes, the bores crossing inside."""
    block = box(0.08, 0.05, 0.05)
    holes = [cyl(0.007, 0.1, "x", (0, 0, z)) for z in (-0.012, 0.012)]
    holes += [cyl(0.006, 0.07, "z", (x, 0.008, 0)) for x in (-0.026, 0.0, 0.026)]
    holes += [cyl(0.005, 0.07, "y", (x, 0, 0)) for x in (-0.013, 0.013)]
    return block - union(holes)


OBJECTS = (
    (ObjectSpec("perforated_cube", FAMILY, "6 cm cube with two 22 mm cross bores and four "
                "10 mm vertical through-holes"), perforated_cube),
    (ObjectSpec("perforated_cylinder", FAMILY, "6.4 cm cylinder, 8.5 cm tall: 20 mm blind axial "
                "bore, crossed radial bores on three levels"), perforated_cylinder),
    (ObjectSpec("hole_plate", FAMILY, "10 x 7 cm plate, 8 mm thick, ten 8 mm holes and two "
                "18 mm bores"), hole_plate),
    (ObjectSpec("cross_bored_block", FAMILY, "8 x 5 x 5 cm block with seven bores along "
                "x, y and z crossing inside"), cross_bored_block),
)
