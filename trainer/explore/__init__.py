"""``nbv-train explore``: the closed next-best-view loop as a client of the rig server.

* :mod:`trainer.explore.client`: the JSON-lines client of recordings/PROTOCOL.md, and the
  emulated rig server ``--sim`` starts (``nbv-capture serve --sim`` in a subprocess: the
  trainer imports nothing of the daemon);
* :mod:`trainer.explore.config`: the options (:class:`~trainer.explore.config.ExploreConfig`)
  and the policy names, light to import (the CLI's ``--help``);
* :mod:`trainer.explore.policies`: the trained model and the baselines (random,
  new-surface, fixed);
* :mod:`trainer.explore.loop`: the episode (capture, register, Betti numbers and V,
  choose, move), its files and ``--resume``;
* :mod:`trainer.explore.report`: the Markdown summary and the plot.
"""
