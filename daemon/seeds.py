"""Seeds derived from an object's name: stable across runs, machines and library
versions (SHA-256, no generator state), and distinct from object to object.

* :func:`capture_seed`: the default ``--seed`` of ``nbv-capture run`` (the pose schedule,
  the emulator and the simulated camera noise): the first 4 bytes of
  ``sha256(name)`` (UTF-8), big endian, with the top bit cleared (``< 2**31``).
* :func:`name_uniforms`: uniform numbers in [0, 1) from ``sha256(salt + name + counter)``,
  e.g. for the object's mounting (:mod:`daemon.sim.mounting`, its own salt, so the
  mounting is unrelated to the capture seed).
"""

from __future__ import annotations

import hashlib

SEED_LIMIT = 2**31


def capture_seed(name: str) -> int:
    """The capture seed of ``name``: first 4 bytes of SHA-256 of the name, < 2**31."""
    digest = hashlib.sha256(name.encode("utf-8")).digest()
    return int.from_bytes(digest[:4], "big") % SEED_LIMIT


def name_uniforms(name: str, salt: str, counter: int, n: int) -> list[float]:
    """``n`` (at most 4) uniform numbers in [0, 1) from
    ``sha256(salt + "\\0" + name + "\\0" + counter)``, 64 bits each."""
    if not 1 <= n <= 4:
        raise ValueError(f"name_uniforms gives 1 to 4 numbers, not {n}")
    digest = hashlib.sha256(f"{salt}\0{name}\0{counter}".encode()).digest()
    return [int.from_bytes(digest[8 * k:8 * k + 8], "big") / 2.0**64 for k in range(n)]
