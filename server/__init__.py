"""The perch-jax HTTP service (FastAPI). Routes are thin: the work is in the perch_jax library."""
