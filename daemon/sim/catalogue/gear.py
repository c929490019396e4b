"""Family ``gear``: flat wheels with teeth, spokes and lightening holes."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from daemon.sim.catalogue._shapes import (
    SEGMENTS,
    ObjectSpec,
    box,
    cyl,
    manifold,
    polar,
    union,
)

FAMILY = "gear"


def gear() -> Any:
    m = manifold()
    n_teeth, r_root, r_tip = 18, 0.038, 0.045
    pitch = 2 * math.pi / n_teeth
    pts = []
    for k in range(n_teeth):
        a0 = k * pitch
        for frac, r in ((-0.5, r_root), (-0.25, r_root), (-0.13, r_tip), (0.13, r_tip),
                        (0.25, r_root)):
            a = a0 + frac * pitch
            pts.append((r * math.cos(a), r * math.sin(a)))
    outline = m.CrossSection([np.array(pts)])
    holes = [m.CrossSection.circle(0.009, SEGMENTS)]
    for k in range(5):
        a = 2 * math.pi * k / 5 + math.pi / 2
        holes.append(m.CrossSection.circle(0.008, SEGMENTS).translate(
            (0.024 * math.cos(a), 0.024 * math.sin(a))))
    profile = outline - m.CrossSection.batch_boolean(holes, m.OpType.Add)
    return m.Manifold.extrude(profile, 0.018).translate((0, 0, -0.009))


def _disc_z(profile: list[tuple[float, float]]) -> Any:
    """Revolve a closed (radius, z) polygon about the z axis."""
    m = manifold()
    return m.Manifold.revolve(m.CrossSection([np.asarray(profile)]), 96)


def spoked_pulley() -> Any:
    """V-groove rim and hub joined by five spokes (open between them)."""
    rim = _disc_z([(0.034, -0.008), (0.042, -0.008), (0.042, -0.006), (0.037, 0.0),
                   (0.042, 0.006), (0.042, 0.008), (0.034, 0.008)])
    hub = cyl(0.011, 0.02, "z") - cyl(0.004, 0.03, "z")
    spokes = []
    for k in range(5):
        a = 2 * math.pi * k / 5
        spoke = box(0.026, 0.005, 0.008).rotate((0, 0, math.degrees(a)))
        spokes.append(spoke.translate((*polar(0.0225, a), 0)))
    key = box(0.003, 0.004, 0.03, (0.0045, 0, 0))
    return union([rim, hub - key, *spokes])


def sprocket() -> Any:
    """Thin chain sprocket: 24 roller seats, a bore with a keyway, four round windows."""
    m = manifold()
    n, r_out = 24, 0.046
    disc = m.CrossSection.circle(r_out, 2 * SEGMENTS * 2)
    seats = [m.CrossSection.circle(0.0042, 24).translate(polar(r_out, 2 * math.pi * k / n))
             for k in range(n)]
    windows = [m.CrossSection.circle(0.009, SEGMENTS).translate(
        polar(0.024, math.pi / 4 + k * math.pi / 2)) for k in range(4)]
    bore = m.CrossSection.circle(0.007, SEGMENTS) + m.CrossSection.square(
        (0.004, 0.004), True).translate((0.007, 0))
    cut = m.CrossSection.batch_boolean([*seats, *windows, bore], m.OpType.Add)
    return m.Manifold.extrude(disc - cut, 0.006).translate((0, 0, -0.003))


def flanged_wheel() -> Any:
    """Rail wheel: tread with a flange, a thin web with six holes, a long hub."""
    wheel = _disc_z([(0.006, -0.016), (0.014, -0.016), (0.014, -0.003), (0.034, -0.003),
                     (0.034, -0.011), (0.040, -0.011), (0.043, -0.008), (0.043, -0.005),
                     (0.038, -0.003), (0.038, 0.011), (0.031, 0.011), (0.031, 0.003),
                     (0.014, 0.003), (0.014, 0.016), (0.006, 0.016)])
    holes = [cyl(0.0055, 0.02, "z", (*polar(0.0225, k * math.pi / 3), 0)) for k in range(6)]
    return wheel - union(holes)


OBJECTS = (
    (ObjectSpec("gear", FAMILY, "9 cm spur gear, 18 teeth, bore and five lightening holes"),
     gear),
    (ObjectSpec("spoked_pulley", FAMILY, "8.4 cm V-groove pulley, five spokes, keyed hub"),
     spoked_pulley),
    (ObjectSpec("sprocket", FAMILY, "9.2 cm chain sprocket, 6 mm thick, 24 roller seats, "
                "keyed bore, four windows"), sprocket),
    (ObjectSpec("flanged_wheel", FAMILY, "8.6 cm flanged rail wheel, 6 mm web with six "
                "holes, 32 mm hub"), flanged_wheel),
)
