"""The offline trainer: recordings -> TUR -> Betti hash table -> bandit policy."""

__version__ = "0.1.0"
