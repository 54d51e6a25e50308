"""Simulated sensors (pure: they take a PyBullet client and a pose, they know no bus)."""
