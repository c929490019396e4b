"""The trainer's first stage: from recordings to each object's registered views.

* :mod:`trainer.views.ingest`: one streaming pass over an object's recorded sessions;
* :mod:`trainer.views.buckets`: buckets of poses and their representatives;
* :mod:`trainer.views.store`: the view store's format (``FORMAT.md``), read side and writer;
* :mod:`trainer.views.build`: build or refresh the store (ingest, TUR, filter, write);
* :mod:`trainer.views.tur_stage`: the ``nbv-train tur`` stage (a union of chosen views).

Registration itself is :mod:`trainer.tur`, a library below this package.
"""
