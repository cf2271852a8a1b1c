"""Upper bounds on budgets and counts, shared by study specs and command-line options.

A typo such as ``eval_episodes = 1e12`` must be refused up front rather than run
until the machine runs out of memory. Each bound is far above what a real study
needs (a confirmation uses 200 episodes, a trial's fine-tune 10,000 actions).
"""

from __future__ import annotations

MAX_SEED = 2**31 - 1  # numpy and torch both take it
MAX_EPISODES = 100_000  # evaluation episodes of one run (about 2 days on 2 cores)
MAX_BATCH_ACTIONS = 1_000_000  # actions per TRPO batch (about 0.5 GB of rollouts)
MAX_ITERATIONS = 100_000  # TRPO iterations of one fine-tune or stage
MAX_HORIZON_S = 600.0  # seconds per episode; the paper's episodes are 10 to 30 s
MAX_WORKERS = 256  # processes on one machine
SAMPLING_WORKERS = 2  # sampling processes a run starts unless told otherwise: the 2 cores it was built on
MAX_TRIALS = 1_000_000  # trials of one 'study run'
