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
    """A 63-bit seed for one path, from the run's seed and the path's index.

    Trailing zero indices do not change it (SeedSequence pads its entropy with zeros):
    ``path_seed(s, i) == path_seed(s, i, 0, 0)``, so a training iteration ``i``'s first path
    (shard 0, path 0) starts where evaluation episode ``i`` of the same seed starts. A
    confirmation's evaluation seeds are derived apart from its fine-tune seeds (tested); a
    screening, and ``bench finetune`` with ``--seed`` equal to ``--finetune-seed``, evaluate
    on the fine-tune's seed, so their first ``iterations`` episodes share one training path's
    start each (which ``bench finetune`` says). Kept as it is: another derivation would
    change every training path, and with it every committed training and fine-tune number."""
    return int(np.random.SeedSequence([seed, *index]).generate_state(1, np.uint64)[0] >> np.uint64(1))
