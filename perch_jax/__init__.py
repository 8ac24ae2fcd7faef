"""perch-jax: multi-object pose estimation by deliberative perception (PERCH), in JAX."""

__version__ = "0.1.0"
