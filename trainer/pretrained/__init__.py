"""Portable, pickle-free model files of the benchmark's default policy.

* :mod:`.trees`: regression trees as flat arrays, their numpy evaluator, the export from
  a fitted ``HistGradientBoostingRegressor``;
* :mod:`.metadata`: the file's typed metadata (training config, data, figures);
* :mod:`.format`: reading and writing the ``.npz`` file (its FORMAT section);
* :mod:`.export`: a file from a benchmark run's ``bundle.pkl`` (``nbv-train export-model``);
* :mod:`.observe` and :mod:`.predictor`: the benchmark's observation of views and the
  ranking of the next views (``nbv-train predict`` and ``explore``);
* :mod:`.shipped`: where the shipped ``default.npz`` is.

Nothing here is imported by ``nbv-train --help``.
"""
