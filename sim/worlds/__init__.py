"""Tunnel worlds: cross-section profiles, swept tunnel meshes, procedural textures, mesh I/O."""
