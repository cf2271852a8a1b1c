"""Seeds derived from a run's seed, so results never depend on which worker ran what."""

from __future__ import annotations

import numpy as np

# Independent streams from one path seed: the environment's start noise and the actor's
# exploration noise must not be the same numbers (default_rng(s) on both sides made the
# first action noise and the start offset correlate at 0.75).
ENV_STREAM, ACTOR_STREAM = 0, 1
DESIGN_STREAM = 2  # the designs a training iteration is spread over (from the iteration's seed)


def stream_rng(seed: int, stream: int) -> np.random.Generator:
    """A generator for one consumer (``ENV_STREAM``, ``ACTOR_STREAM``) of a path seed."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(stream,)))


def path_seed(seed: int, *index: int) -> int:
    """A 63-bit seed for one path, from the run's seed and the path's index."""
    return int(np.random.SeedSequence([seed, *index]).generate_state(1, np.uint64)[0] >> np.uint64(1))
