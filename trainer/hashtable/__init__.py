"""The Betti hash table: every single view and view pair of each object, computed once
(locally or on a Dask cluster), stored in SQLite, loaded as :class:`trainer.tables.ObjectTable`.

The names below are imported from their submodules on first use, so that reading a
table (:mod:`trainer.hashtable.db`, as ``nbv-train train`` and ``eval`` do) does not import
the Betti engine and numba (:mod:`trainer.hashtable.run` does).
"""

from __future__ import annotations

import importlib
import sys
import types
from typing import TYPE_CHECKING

if TYPE_CHECKING:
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

# each exported name -> the submodule that defines it
_EXPORTS = {
    "Entry": "db",
    "HashDB": "db",
    "ObjectRecord": "db",
    "TableMismatchError": "db",
    "TableSettings": "db",
    "load_tables": "db",
    "DaskExecutor": "executor",
    "Executor": "executor",
    "LocalPoolExecutor": "executor",
    "SerialExecutor": "executor",
    "make_executor": "executor",
    "HashConfig": "run",
    "HashSummary": "run",
    "ObjectSummary": "run",
    "run": "run",
    "StoreSource": "sources",
    "ViewSource": "sources",
    "ViewSourceSpec": "sources",
}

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


def __getattr__(name: str) -> object:
    submodule = _EXPORTS.get(name)
    if submodule is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    module = importlib.import_module(f"{__name__}.{submodule}")
    for export, where in _EXPORTS.items():  # bind all of that submodule's names at once
        if where == submodule:
            globals()[export] = getattr(module, export)
    return globals()[name]


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))


class _Package(types.ModuleType):
    """Keeps ``trainer.hashtable.run`` the function: the import system binds a submodule
    it has loaded on its package, and the submodule ``run`` shares the function's name."""

    def __setattr__(self, name: str, value: object) -> None:
        if name == "run" and isinstance(value, types.ModuleType):
            value = value.run
        super().__setattr__(name, value)


sys.modules[__name__].__class__ = _Package
