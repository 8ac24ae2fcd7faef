"""Generic heuristic search, independent of perception.

A*, weighted A* without re-expansions, the original shared MHA*, and Improved MHA* (MHA*++,
Focal-MHA*, Unconstrained-MHA*), all with lazy edge evaluation, anytime incumbents, limits,
deterministic tie-breaking and statistics; and for graphs whose edges may not exist and are
expensive to check (thesis ch. 7, ``esp``): ESP* (expected shortest paths), AEE* (which edge to
evaluate next) and the Lazy WA* baseline. A problem provides ``start``, ``is_goal(s)``,
``successors(s) -> Successors`` (a batch of children with edge costs) and, for lazy edges,
``evaluate(parent, child) -> cost``. The sliding-tile benchmark domain lives in
``benchmarks/tiles.py``, outside the library.

May import: nothing of perception (``perch_jax.errors`` at most).
"""

from perch_jax.search.astar import astar
from perch_jax.search.core import INF, Limits, Result, Stats, Successors
from perch_jax.search.esp import Edge, ProbabilisticGraph, aee_policy, aee_star, esp_star, lazy_weighted_astar
from perch_jax.search.mha import VARIANTS, improved_mha_star, mha_star

__all__ = [
    "astar", "mha_star", "improved_mha_star", "Successors", "Limits", "Result", "Stats", "INF", "VARIANTS",
    "Edge", "ProbabilisticGraph", "esp_star", "aee_policy", "aee_star", "lazy_weighted_astar",
]  # fmt: skip
