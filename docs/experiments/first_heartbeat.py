"""How often a worker killed at the start of a trial leaves a trial with no heartbeat, and
whether the next run fails and retries it.

python docs/experiments/first_heartbeat.py 10
creates the quickstart study on SQLite N times (studies/quickstart.toml, 1 s heartbeats), starts `roach-design
study worker` on it, kills it (SIGKILL) the moment the storage shows a RUNNING trial, and
counts the killed trials that have no row in Optuna's heartbeat table: Optuna's
``fail_stale_trials`` never fails those. After the grace period it runs
Optuna's ``fail_stale_trials`` on the project's storage (as every trial and every `study run` do) and
counts how many of the killed trials are then FAIL with a retry queued. Runs in about 11 s
per kill on 2 cores (SQLite keeps a first heartbeat to the whole second, so it waits 5 s).
"""

from __future__ import annotations

import os
import signal
import sqlite3
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import optuna

from search import study as studies
from search.storage import make_storage

SPEC = Path(__file__).resolve().parents[2] / "studies" / "quickstart.toml"  # killed at once: its size no matter


def one_kill(i: int) -> tuple[bool, bool]:
    """(the killed trial had no heartbeat, the next staleness check failed it and queued its retry)."""
    name = f"kill{i}"
    studies.create(name, SPEC)
    url = studies.default_storage(name)
    proc = subprocess.Popen([sys.executable, "-m", "roach_design.cli", "study", "worker", name, "--storage", url,
                             "--trials", "5", "--heartbeat", "1"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    storage = make_storage(url, heartbeat_s=1)
    while True:
        trials = optuna.load_study(study_name=name, storage=storage).trials
        running = next((t for t in trials if t.state == optuna.trial.TrialState.RUNNING), None)
        if running is not None:
            break
        time.sleep(0.001)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    db = sqlite3.connect(url[len("sqlite:///"):])
    unbeaten = db.execute("SELECT count(*) FROM trial_heartbeats").fetchone()[0] == 0
    db.close()
    time.sleep(5.0)  # past the grace period (3 heartbeats), on SQLite's whole-second clock
    study = optuna.load_study(study_name=name, storage=storage)
    optuna.storages.fail_stale_trials(study)
    trials = study.trials
    retried = trials[running.number].state == optuna.trial.TrialState.FAIL and any(
        studies.retry_of(t) == running.number for t in trials)
    return unbeaten, retried


def main(n: int) -> None:
    optuna.logging.set_verbosity(optuna.logging.ERROR)
    root = Path(tempfile.mkdtemp())
    os.environ[studies.RUNS_ENV] = str(root / "runs")
    results = [one_kill(i) for i in range(n)]
    unbeaten = sum(u for u, _ in results)
    print(f"{n} workers killed at their first RUNNING trial: {unbeaten} left the trial with no heartbeat")
    print(f"failed and retried by the next staleness check after the grace period: {sum(r for _, r in results)} of {n} "
          f"({sum(r for u, r in results if u)} of the {unbeaten} with no heartbeat)")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 10)
