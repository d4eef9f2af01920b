"""Cloth simulation: garments, collision world, XPBD solver, depth camera, trial protocol."""
