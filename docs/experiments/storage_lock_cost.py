"""What SQLite's BEGIN IMMEDIATE (search.storage._serialize_sqlite) costs a trial.

    python docs/experiments/storage_lock_cost.py [TRIALS] [REPEATS]

Each process loads the study through ``make_storage`` and runs TRIALS bare trials (ask,
8 user attributes, one intermediate value, tell: about what a study trial writes), with
the lock and with it switched off, 1 and 2 processes, alternating REPEATS times. Prints
milliseconds of storage work a trial per process. The lock is there for correctness
(two workers must not pop one queued trial); this measures that it is cheap beside a
trial's seconds of simulation.
"""

from __future__ import annotations

import multiprocessing as mp
import sys
import tempfile
import time
import warnings


def _work(url: str, trials: int, locked: bool, out: mp.Queue) -> None:
    warnings.simplefilter("ignore")
    import optuna

    from search import storage

    optuna.logging.set_verbosity(optuna.logging.ERROR)
    if not locked:
        storage._serialize_sqlite = lambda engine: None
    study = optuna.load_study(study_name="cost", storage=storage.make_storage(url))
    dist = optuna.distributions.FloatDistribution(0.0, 1.0)
    t0 = time.perf_counter()
    for _ in range(trials):
        trial = study.ask({"x": dist})
        for k in range(8):
            trial.set_user_attr(f"a{k}", k)
        trial.report(0.5, 0)
        study.tell(trial, 0.5)
    out.put(1000.0 * (time.perf_counter() - t0) / trials)


def _run(procs: int, trials: int, locked: bool) -> list[float]:
    import optuna

    optuna.logging.set_verbosity(optuna.logging.ERROR)
    url = f"sqlite:///{tempfile.mkdtemp()}/cost.db"
    optuna.create_study(study_name="cost", storage=url)
    ctx = mp.get_context("spawn")
    out = ctx.Queue()
    ps = [ctx.Process(target=_work, args=(url, trials, locked, out)) for _ in range(procs)]
    for p in ps:
        p.start()
    for p in ps:
        p.join()
    return sorted(out.get() for _ in ps)


def main() -> None:
    warnings.simplefilter("ignore")
    trials = int(sys.argv[1]) if len(sys.argv) > 1 else 100
    repeats = int(sys.argv[2]) if len(sys.argv) > 2 else 2
    for r in range(repeats):
        for procs in (1, 2):
            for locked in (True, False):
                ms = _run(procs, trials, locked)
                print(f"repeat {r}  {procs} process(es)  lock {'on ' if locked else 'off'}  "
                      f"ms a trial: {', '.join(f'{m:.1f}' for m in ms)}", flush=True)


if __name__ == "__main__":
    main()
