"""TUR: transform, union, registration of the views of one object (a library: the
stage that ingests recordings and keeps the registered views is :mod:`trainer.views`).

* :mod:`trainer.tur.transform`: camera frame -> object frame from the recorded rig;
* :mod:`trainer.tur.registration`: one ICP registration and its acceptance check;
* :mod:`trainer.tur.multiview`: all views of an object into one frame (global/pairwise);
* :mod:`trainer.tur.union`: concatenation and filters;
* :mod:`trainer.tur.config`: the typed configuration.

Simulated views of a mesh for its tests and benchmarks: :mod:`trainer.testing.rig`.
"""
