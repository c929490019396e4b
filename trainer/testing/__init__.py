"""Seeded synthetic data for the trainer's tests and benchmarks (no recordings needed).

* :mod:`trainer.testing.surfaces`: noisy samples of surfaces with known topology (tori,
  spheres, boxes with holes), partial views and their unions;
* :mod:`trainer.testing.rig`: a small pinhole renderer of a mesh on the rig and sessions
  of its views written as recordings (for TUR and the view store);
* :mod:`trainer.testing.view_sources`: view sources for the Betti hash table;
* :mod:`trainer.testing.tables`: Betti tables and view clouds with a known structure.

No module of the trainer imports this package (an import-linter contract); only
``tests/`` and ``bench/`` do.
"""
