"""The capture daemon: drives the rig (motors + camera) and writes recordings."""

__version__ = "0.1.0"
