"""Family ``bracket``: thin-walled sheet-metal-like parts with holes and slots."""

from __future__ import annotations

from typing import Any

import numpy as np

from daemon.sim.catalogue._shapes import ObjectSpec, box, cyl, manifold, union

FAMILY = "bracket"


def bracket() -> Any:
    m = manifold()
    base = box(0.10, 0.006, 0.06, (0, 0.027, 0))  # top face at y = 0.024
    web = box(0.10, 0.054, 0.006, (0, -0.003, 0))  # faces at z = +-0.003
    # rib: right triangle, legs 24 mm along the base (z) and 40 mm up the web (-y),
    # extruded 3 mm along x. Profile (u, v) -> (z, -y), extrusion w -> x (a rotation).
    rib2d = m.CrossSection([np.array([[0.0, 0.0], [0.024, 0.0], [0.0, 0.040]])])
    axes = np.array([[0.0, 0.0, 1.0, 0.0], [0.0, -1.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0]])
    rib = m.Manifold.extrude(rib2d, 0.003).translate((0, 0, -0.0015)).transform(axes)
    ribs = [rib.translate((x, 0.024, 0.003)) for x in (-0.032, 0.032)]
    ribs += [r.mirror((0, 0, 1)) for r in ribs]
    body = union([base, web, *ribs])
    holes = [cyl(0.0035, 0.02, "y", (sx * 0.042, 0.027, sz * 0.019))
             for sx in (-1, 1) for sz in (-1, 1)]
    holes.append(cyl(0.012, 0.02, "z", (0, -0.006, 0)))
    slot = union([cyl(0.004, 0.02, "z", (x, -0.006, 0)) for x in (-0.025, -0.019)]
                 + [box(0.006, 0.008, 0.02, (-0.022, -0.006, 0))])
    return body - union([*holes, slot, slot.mirror((1, 0, 0))])


def _slot(length: float, radius: float, axis: str, at: tuple[float, float, float],
          along: str = "x") -> Any:
    """A stadium-shaped cutter: two cylinders along ``axis`` joined by a box, the slot
    running along ``along``."""
    x, y, z = at
    half = length / 2 - radius
    ends = [(x - half, y, z), (x + half, y, z)] if along == "x" else \
        [(x, y, z - half), (x, y, z + half)]
    size = {"x": [2 * half, 2 * radius, 2 * radius], "z": [2 * radius, 2 * radius, 2 * half]}[
        along]
    size[{"x": 0, "y": 1, "z": 2}[axis]] = 0.03
    cutters = [cyl(radius, 0.03, axis, e) for e in ends]
    return union([*cutters, box(size[0], size[1], size[2], at)])


def l_bracket() -> Any:
    """Angle bracket: two 5 mm legs at 90 degrees, two holes and a slot, a gusset."""
    m = manifold()
    t = 0.005
    horiz = box(0.08, t, 0.06, (0, 0.03 - t / 2, 0))  # along z, at the bottom (+y)
    vert = box(0.08, 0.06, t, (0, 0, -0.03 + t / 2))  # along -y, at the back (-z)
    gusset2d = m.CrossSection([np.array([[0.0, 0.0], [0.03, 0.0], [0.0, 0.03]])])
    axes = np.array([[0.0, 0.0, 1.0, 0.0], [0.0, -1.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0]])
    gusset = m.Manifold.extrude(gusset2d, 0.004).translate((0, 0, -0.002)).transform(axes)
    gusset = gusset.translate((0, 0.03 - t, -0.03 + t))
    body = union([horiz, vert, gusset])
    cuts = [cyl(0.0045, 0.02, "y", (x, 0.027, 0.012)) for x in (-0.026, 0.026)]
    cuts += [cyl(0.0045, 0.02, "z", (x, -0.012, -0.027)) for x in (-0.026, 0.026)]
    cuts.append(_slot(0.03, 0.004, "z", (0, -0.016, -0.027)))
    return body - union(cuts)


def u_channel() -> Any:
    """U channel: 4 mm base and walls, two slots in the base, holes in both walls."""
    t = 0.004
    base = box(0.10, t, 0.05, (0, 0.025 - t / 2, 0))
    walls = [box(0.10, 0.05, t, (0, 0, s * (0.025 - t / 2))) for s in (-1, 1)]
    body = union([base, *walls])
    cuts = [_slot(0.03, 0.005, "y", (x, 0.023, 0)) for x in (-0.025, 0.025)]
    cuts += [cyl(0.006, 0.07, "z", (x, -0.008, 0)) for x in (-0.03, 0.0, 0.03)]
    return body - union(cuts)


OBJECTS = (
    (ObjectSpec("bracket", FAMILY, "10 cm T-bracket: base plate with 4 holes, web with a bore "
                "and two slots, four 3 mm ribs"), bracket),
    (ObjectSpec("l_bracket", FAMILY, "8 cm angle bracket, 5 mm legs with four holes and a "
                "slot, one gusset"), l_bracket),
    (ObjectSpec("u_channel", FAMILY, "10 cm U channel, 4 mm walls, two slots in the base, "
                "three cross bores through both walls"), u_channel),
)
