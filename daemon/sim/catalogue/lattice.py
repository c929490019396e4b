"""Family ``lattice``: open frames of thin struts (many small through-holes)."""

from __future__ import annotations

import itertools
import math
from typing import Any

import numpy as np

from daemon.sim.catalogue._shapes import ObjectSpec, box, sphere, strut, union

FAMILY = "lattice"


def lattice() -> Any:
    nodes = (-0.037, 0.0, 0.037)
    t, length = 0.006, 0.08
    bars = []
    for a in nodes:
        for b in nodes:
            bars.append(box(length, t, t, (0, a, b)))
            bars.append(box(t, length, t, (a, 0, b)))
            bars.append(box(t, t, length, (a, b, 0)))
    return union(bars)


def _frame(nodes: list[tuple[float, float, float]], edges: list[tuple[int, int]],
           radius: float, node_radius: float) -> Any:
    parts = [strut(nodes[i], nodes[j], radius) for i, j in edges]
    parts += [sphere(node_radius, p) for p in nodes]
    return union(parts)


def octahedral_frame() -> Any:
    """The 12 edges of an octahedron (vertices 4.5 cm out on the axes), ball joints."""
    r = 0.045
    nodes = [(s * r, 0.0, 0.0) for s in (-1, 1)] + [(0.0, s * r, 0.0) for s in (-1, 1)] \
        + [(0.0, 0.0, s * r) for s in (-1, 1)]
    edges = [(i, j) for i, j in itertools.combinations(range(6), 2) if i // 2 != j // 2]
    return _frame(nodes, edges, 0.003, 0.005)


def tetra_truss() -> Any:
    """A tetrahedron's six edges plus four struts to its centre, ball joints."""
    a = 0.052
    nodes = [(a, -a, a), (-a, -a, -a), (-a, a, a), (a, a, -a)]
    nodes = [(x / math.sqrt(3), y / math.sqrt(3), z / math.sqrt(3)) for x, y, z in nodes]
    centre = (0.0, 0.0, 0.0)
    edges = [*itertools.combinations(range(4), 2), *((i, 4) for i in range(4))]
    return _frame([*nodes, centre], edges, 0.0035, 0.006)


def braced_cube() -> Any:
    """A 7 cm cube frame (12 edges) with its four body diagonals."""
    h = 0.035
    nodes = [(x, y, z) for x in (-h, h) for y in (-h, h) for z in (-h, h)]
    edges = [(i, j) for i, j in itertools.combinations(range(8), 2)
             if int(np.sum(np.abs(np.subtract(nodes[i], nodes[j])) > 0)) == 1]
    edges += [(i, 7 - i) for i in range(4)]
    return _frame(nodes, edges, 0.003, 0.0045)


def grid_2x2() -> Any:
    """A 2 x 2 x 1 grid of cells: 9 cm square, 3 cm deep, round bars."""
    cells = [(i, j, k) for i in range(3) for j in range(3) for k in range(2)]
    nodes = [(0.045 * (i - 1), 0.045 * (j - 1), 0.03 * (k - 0.5)) for i, j, k in cells]
    edges = [(a, b) for a, b in itertools.combinations(range(len(cells)), 2)
             if sum(abs(p - q) for p, q in zip(cells[a], cells[b], strict=True)) == 1]
    return _frame(nodes, edges, 0.0028, 0.0042)


OBJECTS = (
    (ObjectSpec("lattice", FAMILY, "8 cm cubic lattice of 27 struts, 6 mm square"), lattice),
    (ObjectSpec("octahedral_frame", FAMILY, "9 cm octahedron of 12 round 6 mm struts with "
                "ball joints"), octahedral_frame),
    (ObjectSpec("tetra_truss", FAMILY, "tetrahedral truss, 8.5 cm edges, ten struts to a "
                "central node"), tetra_truss),
    (ObjectSpec("braced_cube", FAMILY, "7 cm cube frame with its four body diagonals"),
     braced_cube),
    (ObjectSpec("grid_2x2", FAMILY, "9 cm square 2 x 2 grid of cells, 3 cm deep, 5.6 mm "
                "bars"), grid_2x2),
)
