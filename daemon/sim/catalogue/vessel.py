"""Family ``vessel``: open containers (deep concavities, thin walls, handles)."""

from __future__ import annotations

import math
from typing import Any

from daemon.sim.catalogue._shapes import (
    SEGMENTS,
    ObjectSpec,
    cyl,
    manifold,
    revolve_y,
    ring_handle,
    union,
)

FAMILY = "vessel"


def mug() -> Any:
    m = manifold()
    body = cyl(0.04, 0.09, "y")
    cavity = cyl(0.036, 0.09, "y", (0, -0.006, 0))  # 6 mm bottom at +y, open at -y
    handle = m.Manifold.revolve(m.CrossSection.circle(0.006, 24).translate((0.025, 0)),
                                SEGMENTS, 180.0)  # half torus in the xy plane, y >= 0
    handle = handle.rotate((0, 0, -90)).translate((0.038, 0, 0))  # now x >= 0.038
    return (body + handle) - cavity


def cup() -> Any:
    """Tapered cup, 3 mm wall, a foot ring underneath, no handle."""
    return revolve_y([(0.0, 0.004), (0.022, 0.004), (0.022, 0.0), (0.027, 0.0),
                      (0.027, 0.006), (0.037, 0.085), (0.034, 0.085), (0.024, 0.009),
                      (0.0, 0.009)])


def bowl() -> Any:
    """Shallow bowl: a 4 mm spherical shell on a foot ring."""
    outer, inner, n = 0.055, 0.051, 24
    c = outer + 0.004  # sphere centre height: the outer bottom 4 mm above the table

    def h(radius: float, r: float) -> float:
        return c - math.sqrt(radius * radius - r * r)

    pts = [(0.0, c - outer)]
    pts += [(0.02 * k / 6, h(outer, 0.02 * k / 6)) for k in range(1, 7)]
    pts += [(0.02, 0.0), (0.024, 0.0)]
    lo, hi = math.asin(0.024 / outer), math.radians(80)
    pts += [(outer * math.sin(a), c - outer * math.cos(a))
            for a in (lo + (hi - lo) * k / n for k in range(n + 1))]
    pts += [(inner * math.sin(a), c - inner * math.cos(a))
            for a in (hi * k / n for k in range(n, 0, -1))]
    pts.append((0.0, c - inner))
    return revolve_y(pts, segments=64)


def jug() -> Any:
    """Bellied jug with a narrower neck, a pouring lip and a handle."""
    outer = [(0.0, 0.0), (0.03, 0.0), (0.038, 0.02), (0.038, 0.045), (0.028, 0.07),
             (0.026, 0.095), (0.0, 0.095)]
    inner = [(0.0, 0.005), (0.027, 0.005), (0.035, 0.021), (0.035, 0.044), (0.025, 0.069),
             (0.023, 0.1), (0.0, 0.1)]
    body = revolve_y(outer) - revolve_y(inner)
    lip = manifold().Manifold.cylinder(0.012, 0.008, 0.002, 24, True).rotate(
        (0, 90, 0)).translate((-0.029, -0.091, 0))
    handle = ring_handle(0.02, 0.005, 0.027).translate((0, -0.04, 0))
    return union([body, handle, lip]) - revolve_y(inner)


OBJECTS = (
    (ObjectSpec("mug", FAMILY, "mug, 8 cm across and 9 cm tall, 4 mm wall, ring handle"),
     mug),
    (ObjectSpec("cup", FAMILY, "tapered cup, 7.4 cm across, 8.5 cm tall, 3 mm wall, foot "
                "ring"), cup),
    (ObjectSpec("bowl", FAMILY, "shallow bowl, 10.8 cm across, 4 mm shell, foot ring"),
     bowl),
    (ObjectSpec("jug", FAMILY, "bellied jug, 9.5 cm tall, narrow neck, pouring lip, ring "
                "handle"), jug),
)
