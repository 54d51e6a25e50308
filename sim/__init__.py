"""Simulator: tunnel worlds, PyBullet scene loading and simulated sensors (bus-free core)."""
