"""Terrains (thesis 5.4-5.6 worlds): the piecewise-constant Heightfield (heightfield.py), seeded
generators (generators.py), mesh and texture export (mesh.py, textures.py). Pure numpy, scipy and
numba; see docs/terrain.md. Nothing is imported here, so loading a scenario stays light."""
