"""Keys of the scene tree's states and edges."""


def key_of(gids) -> tuple:
    """The key of a set of placements: a multiset (sorted gids), so that replicates of one model
    can all be "not found" (they share that placement's gid)."""
    return tuple(sorted(gids))
