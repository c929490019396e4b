"""Motor and camera settings of the rig, as data files (TOML / JSON / udev rules)."""

from __future__ import annotations

from pathlib import Path

CONFIG_DIR = Path(__file__).resolve().parent


def config_path(name: str) -> Path:
    """Path of a shipped configuration file, e.g. ``config_path("rig.toml")``."""
    path = CONFIG_DIR / name
    if not path.exists():
        shipped = sorted(p.name for p in CONFIG_DIR.rglob("*") if p.is_file() and p.suffix != ".py")
        raise FileNotFoundError(f"no shipped config {name!r} in {CONFIG_DIR}; have: {shipped}")
    return path
