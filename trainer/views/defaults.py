"""The defaults of the view store's settings (:class:`trainer.views.store.StoreSettings`)
in a module that imports nothing, so that the command lines read them without loading
the store."""

from __future__ import annotations

N_YAW = 20  # yaw buckets over the full turn (the paper's grid)
N_PITCH = 10  # pitch buckets over the pitch limits
VIEWS_PER_BUCKET = 1  # captures kept per bucket, the nearest to its centre first
