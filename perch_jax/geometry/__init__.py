"""Geometry: cameras, object models and their depth renders.

The camera (pinhole intrinsics, rays, back-projection); object models (mesh loading and checks,
units, render meshes, the on-disk preprocessing cache), their resting poses, symmetries and
volume V(O) as a signed distance grid; the project's own demo shapes; and the renderer: exact
batched depth by ray-triangle intersection in JAX. The renderer lives here, not in ``scoring``,
because model loading itself renders (the back-face culling check of every render mesh), as do
the synthetic generator and VSD; ``scoring`` builds the cost programs on top of it.

May import: ``perch_jax.errors`` only.
"""
