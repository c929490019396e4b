"""The Betti hash table: every single view and view pair of each object, computed once
(locally or on a Dask cluster), stored in SQLite, loaded as :class:`trainer.tables.ObjectTable`."""

from trainer.hashtable.db import (
    Entry,
    HashDB,
    ObjectRecord,
    TableMismatchError,
    TableSettings,
    load_tables,
)
from trainer.hashtable.executor import (
    DaskExecutor,
    Executor,
    LocalPoolExecutor,
    SerialExecutor,
    make_executor,
)
from trainer.hashtable.run import HashConfig, HashSummary, ObjectSummary, run
from trainer.hashtable.sources import StoreSource, ViewSource, ViewSourceSpec

__all__ = [
    "DaskExecutor",
    "Entry",
    "Executor",
    "HashConfig",
    "HashDB",
    "HashSummary",
    "LocalPoolExecutor",
    "ObjectRecord",
    "ObjectSummary",
    "SerialExecutor",
    "StoreSource",
    "TableMismatchError",
    "TableSettings",
    "ViewSource",
    "ViewSourceSpec",
    "load_tables",
    "make_executor",
    "run",
]
