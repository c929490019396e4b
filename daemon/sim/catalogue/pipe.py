"""Family ``pipe``: hollow pipe fittings (thin walls, internal cavities open at the
ends)."""

from __future__ import annotations

from typing import Any

from daemon.sim.catalogue._shapes import ObjectSpec, cyl, manifold, revolve_y, union

FAMILY = "pipe"


def pipe_tee() -> Any:
    outer = union([cyl(0.018, 0.10, "x"), cyl(0.018, 0.05, "y", (0, 0.025, 0))])
    inner = union([cyl(0.0145, 0.11, "x"), cyl(0.0145, 0.06, "y", (0, 0.03, 0))])
    return outer - inner


def pipe_cross() -> Any:
    """Four-way cross lying flat (arms along x and z), a socket collar on every arm."""
    outer = union([cyl(0.016, 0.10, "x"), cyl(0.016, 0.10, "z")]
                  + [cyl(0.019, 0.014, "x", (s * 0.043, 0, 0)) for s in (-1, 1)]
                  + [cyl(0.019, 0.014, "z", (0, 0, s * 0.043)) for s in (-1, 1)])
    inner = union([cyl(0.013, 0.11, "x"), cyl(0.013, 0.11, "z")])
    return outer - inner


def pipe_elbow() -> Any:
    """90-degree elbow (bend radius 35 mm) with straight ends and flanges."""
    m = manifold()
    bend_r, r_out, r_in = 0.035, 0.015, 0.012

    def bend(radius: float) -> Any:
        return m.Manifold.revolve(m.CrossSection.circle(radius, 32).translate((bend_r, 0)),
                                  128, 90.0)  # quarter torus from +x to +y, about z

    outer = union([bend(r_out), cyl(r_out, 0.022, "y", (bend_r, -0.011, 0)),
                   cyl(r_out, 0.022, "x", (-0.011, bend_r, 0)),
                   cyl(0.021, 0.005, "y", (bend_r, -0.0195, 0)),
                   cyl(0.021, 0.005, "x", (-0.0195, bend_r, 0))])
    inner = union([bend(r_in), cyl(r_in, 0.03, "y", (bend_r, -0.014, 0)),
                   cyl(r_in, 0.03, "x", (-0.014, bend_r, 0))])
    return outer - inner


def pipe_reducer() -> Any:
    """Concentric reducer from 48 to 28 mm, 3 mm wall, with a small side port, lying
    along x (the port pointing down)."""
    outer = [(0.0, 0.0), (0.024, 0.0), (0.024, 0.03), (0.014, 0.06), (0.014, 0.095),
             (0.0, 0.095)]
    inner = [(0.0, -0.01), (0.021, -0.01), (0.021, 0.031), (0.011, 0.061), (0.011, 0.105),
             (0.0, 0.105)]
    port = cyl(0.006, 0.016, "x", (0.028, -0.015, 0))
    port_hole = cyl(0.0035, 0.03, "x", (0.026, -0.015, 0))
    solid = union([revolve_y(outer), port]) - union([revolve_y(inner), port_hole])
    return solid.rotate((0, 0, 90))


OBJECTS = (
    (ObjectSpec("pipe_tee", FAMILY, "10 cm hollow pipe tee, 3.5 mm wall", held_out=True),
     pipe_tee),
    (ObjectSpec("pipe_cross", FAMILY, "10 cm four-way pipe cross, 3 mm wall, socket "
                "collars"), pipe_cross),
    (ObjectSpec("pipe_elbow", FAMILY, "90-degree pipe elbow, 30 mm tube, 3 mm wall, two "
                "flanges"), pipe_elbow),
    (ObjectSpec("pipe_reducer", FAMILY, "9.5 cm concentric pipe reducer 48 -> 28 mm, side "
                "port"), pipe_reducer),
)
