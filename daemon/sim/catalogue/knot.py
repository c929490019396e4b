"""Family ``knot``: tubes along closed curves: knots, tori, linked rings (genus >= 1,
holes seen only from some directions)."""

from __future__ import annotations

from typing import Any

from daemon.sim.catalogue._shapes import (
    Arrays,
    ObjectSpec,
    manifold,
    torus_knot_curve,
    tube_along,
    union,
)

FAMILY = "knot"


def torus_knot() -> Arrays:
    return tube_along(torus_knot_curve(2, 3, 0.015), 0.0065)


def knot_2_5() -> Arrays:
    """The (2, 5) torus knot (cinquefoil), more strands and tighter than the trefoil."""
    return tube_along(torus_knot_curve(2, 5, 0.015, n=600, lift=1.6), 0.006)


def _torus(major_m: float, minor_m: float) -> Any:
    m = manifold()
    return m.Manifold.revolve(m.CrossSection.circle(minor_m, 32).translate((major_m, 0)), 96)


def torus() -> Any:
    """A plain torus (a ring in the xy plane: the hole faces the camera at neutral)."""
    return _torus(0.036, 0.012)


def linked_rings() -> Any:
    """Two linked rings (a Hopf link) at right angles; two separate solids."""
    a = _torus(0.03, 0.006).translate((-0.015, 0, 0))  # in the xy plane
    b = _torus(0.03, 0.006).rotate((90, 0, 0)).translate((0.015, 0, 0))  # in the xz plane
    return union([a, b])


OBJECTS = (
    (ObjectSpec("torus_knot", FAMILY, "10 cm trefoil (2,3) torus knot tube", held_out=True),
     torus_knot),
    (ObjectSpec("knot_2_5", FAMILY, "9.9 cm (2,5) torus knot (cinquefoil), 12 mm tube"),
     knot_2_5),
    (ObjectSpec("torus", FAMILY, "9.6 cm torus, 24 mm tube"), torus),
    (ObjectSpec("linked_rings", FAMILY, "two linked 7.2 cm rings of 12 mm wire at right "
                "angles"), linked_rings),
)
