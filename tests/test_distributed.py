"""Many workers on one storage (real PostgreSQL, and SQLite): no trial lost or doubled."""

from __future__ import annotations

import os
import signal
import sqlite3
import subprocess
import sys
import time

import optuna
import pandas as pd
import pytest
import sqlalchemy
import torch

from policies import checkpoint
from policies.trpo import TRPO
from roach_design.sim.env import ACT_DIM, OBS_DIM
from search import study as studies
from search.storage import make_storage

SPEC = """
[study]
base_policy = "{base}"
seed = 1
[task]
scenario = "II"
horizon_s = {horizon}
[budget]
finetune_iterations = 1
finetune_batch_actions = 60
eval_episodes = {episodes}
[sampler]
kind = "random"
[pruner]
kind = "none"
[confirm]  # 'study run' ends with a confirmation: kept tiny, it is not what these tests test
top_k = 1
episodes = 2
finetune_seeds = 1
[space]
"magnets.cover_m" = {{ low = 0.0005, high = 0.003 }}
"""


@pytest.fixture
def env(tmp_path, monkeypatch):
    monkeypatch.setenv(studies.RUNS_ENV, str(tmp_path / "runs"))
    torch.manual_seed(0)
    checkpoint.save(TRPO(OBS_DIM, ACT_DIM), tmp_path / "base")
    return {**os.environ, studies.RUNS_ENV: str(tmp_path / "runs")}


def _spec(tmp_path, horizon=2.0, episodes=3):
    p = tmp_path / "spec.toml"
    p.write_text(SPEC.format(base=tmp_path / "base", horizon=horizon, episodes=episodes))
    return p


def _worker(name, url, trials, env, heartbeat=None):
    cmd = [sys.executable, "-m", "roach_design.cli", "study", "worker", name, "--storage", url, "--trials", str(trials)]
    if heartbeat:
        cmd += ["--heartbeat", str(heartbeat)]
    return subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _quiet(url: str) -> bool:
    """No connection is inside a transaction: a process stopped now holds no lock that a later
    read or write of the test would wait on (SQLite's write lock, a PostgreSQL row lock)."""
    if url.startswith("sqlite"):
        db = sqlite3.connect(url[len("sqlite:///"):], timeout=0.05, isolation_level=None)
        try:
            db.execute("BEGIN IMMEDIATE")
            db.execute("ROLLBACK")
            return True
        except sqlite3.OperationalError:  # locked
            return False
        finally:
            db.close()
    engine = sqlalchemy.create_engine(url, poolclass=sqlalchemy.pool.NullPool)
    try:
        with engine.connect() as conn:
            busy = conn.execute(sqlalchemy.text(
                "SELECT count(*) FROM pg_stat_activity WHERE datname = current_database() "
                "AND backend_type = 'client backend' AND pid <> pg_backend_pid() AND state <> 'idle'")).scalar_one()
    finally:
        engine.dispose()
    return busy == 0


def _stopped(pid: int) -> bool:
    """Every thread stopped (the heartbeat thread stops a moment after the main one)."""
    return all(open(f"/proc/{pid}/task/{t}/stat").read().rsplit(")", 1)[1].split()[0] in "tT"
               for t in os.listdir(f"/proc/{pid}/task"))


def _worker_stopped_in_a_trial(name, backend, request, tmp_path, env, trials, wait_s=300.0):
    """A new study and a `study worker` on it (heartbeat 1 s), returned SIGSTOPped inside a
    trial whose parameters are drawn and with no transaction open, so what the storage shows
    is what it shows after the worker's death: (url, process, storage, that trial). Stopped, not
    just seen: a trial seen running may end before a kill lands, and a worker stopped inside a
    transaction keeps its lock."""
    url = request.getfixturevalue("postgres_url") if backend == "postgres" else None
    studies.create(name, _spec(tmp_path), storage=url)
    url = url or studies.default_storage(name)
    proc = _worker(name, url, trials, env, heartbeat=1)
    storage = make_storage(url, heartbeat_s=1)
    def running() -> optuna.trial.FrozenTrial | None:
        st = optuna.load_study(study_name=name, storage=storage)
        return next((t for t in st.trials if t.state == optuna.trial.TrialState.RUNNING and t.params), None)

    deadline = time.time() + wait_s
    while time.time() < deadline:
        if running() is None:  # starting up: let it run at full speed
            time.sleep(0.2)
            continue
        proc.send_signal(signal.SIGSTOP)
        while not _stopped(proc.pid):
            time.sleep(0.001)
        trial = running() if _quiet(url) else None
        if trial is not None:
            return url, proc, storage, trial
        proc.send_signal(signal.SIGCONT)
        time.sleep(0.05)
    raise AssertionError("the worker never started a trial")


def _rows(name):
    root = studies.run_dir(name) / "results"
    return pd.read_parquet(root / "trials"), (pd.read_parquet(root / "episodes") if (root / "episodes").exists()
                                              else pd.DataFrame(columns=["trial"]))


def test_two_workers_share_one_postgres_study(postgres_url, tmp_path, env) -> None:
    studies.create("pg-pair", _spec(tmp_path), storage=postgres_url)
    procs = [_worker("pg-pair", postgres_url, 3, env) for _ in range(2)]
    for p in procs:
        out, err = p.communicate(timeout=600)
        assert p.returncode == 0, err
    st = optuna.load_study(study_name="pg-pair", storage=make_storage(postgres_url))
    numbers = [t.number for t in st.trials]
    assert len(numbers) == 6 and len(set(numbers)) == 6
    assert all(t.state == optuna.trial.TrialState.COMPLETE for t in st.trials)
    trials, episodes = _rows("pg-pair")
    assert sorted(trials["trial"]) == sorted(numbers)  # each trial's row exactly once
    assert trials["worker"].nunique() == 2  # both workers did some
    assert episodes.groupby("trial").size().eq(3).all() and set(episodes["trial"]) == set(numbers)


@pytest.mark.parametrize("backend", ["postgres", "sqlite"])
def test_a_killed_worker_trial_is_failed_and_retried(backend, request, tmp_path, env) -> None:
    name = f"kill-{backend}"
    url, victim, storage, running = _worker_stopped_in_a_trial(name, backend, request, tmp_path, env, 5)
    victim.send_signal(signal.SIGKILL)  # a lost machine: no chance to clean up
    victim.wait(timeout=30)
    time.sleep(4)  # past the grace period (3 heartbeats)
    # 'study run' notices it (heartbeat callback and its own re-queue of stopped trials): its one
    # trial is the retry, and the run after that does not retry it again
    for _ in range(2):
        rescuer = subprocess.run([sys.executable, "-m", "roach_design.cli", "study", "run", name, "--trials",
                                  "1", "--storage", url, "--no-confirm", "--sampling-workers", "0"],
                                 env={**env, "ROACH_DESIGN_HEARTBEAT_S": "1"},
                                 capture_output=True, text=True, timeout=600)
        assert rescuer.returncode == 0, rescuer.stderr
    st = optuna.load_study(study_name=name, storage=storage)
    killed = st.trials[running.number]
    assert killed.state == optuna.trial.TrialState.FAIL
    retries = [t for t in st.trials if studies.retry_of(t) == running.number]
    assert len(retries) == 1 and retries[0].state == optuna.trial.TrialState.COMPLETE
    assert retries[0].params == killed.params
    assert not any(studies.retry_of(t) == retries[0].number for t in st.trials)
    reason = next(f["reason"] for f in studies.status(name, url)["failures"] if f["trial"] == running.number)
    assert "stopped without finishing" in reason and f"retried as trial {retries[0].number}" in reason
    assert not any(t.state == optuna.trial.TrialState.RUNNING for t in st.trials)
    trials, episodes = _rows(name)
    complete = {t.number for t in st.trials if t.state == optuna.trial.TrialState.COMPLETE}
    assert running.number not in set(trials["trial"])  # the killed trial wrote nothing
    assert sorted(trials["trial"]) == sorted(set(trials["trial"]))  # nothing written twice
    assert complete <= set(trials["trial"]) and set(episodes["trial"]) == complete


@pytest.mark.filterwarnings("ignore:Heartbeat of storage is supposed")  # asked by hand, not in optimize
@pytest.mark.parametrize("backend", ["sqlite", "postgres"])
def test_a_trial_whose_worker_died_before_its_first_heartbeat_is_failed_and_retried(backend, request, tmp_path,
                                                                                     env) -> None:
    """A worker killed between Optuna's ask and its heartbeat thread's first write leaves a
    RUNNING trial with no heartbeat, which Optuna's staleness check never fails (CI saw one stay
    RUNNING for ever): the next run fails it once it is older than the grace period and retries
    it, and leaves alone a trial as old whose heartbeat is fresh."""
    name = f"unbeaten-{backend}"
    url = request.getfixturevalue("postgres_url") if backend == "postgres" else None
    studies.create(name, _spec(tmp_path), storage=url)
    url = url or studies.default_storage(name)
    study = optuna.load_study(study_name=name, storage=make_storage(url, heartbeat_s=1))  # grace 3 s
    lost, alive = study.ask(), study.ask()  # asked, never beaten: as if killed right after the ask
    lost.suggest_float("magnets.cover_m", 0.0005, 0.003)
    studies._requeue_interrupted(study)
    assert study.trials[lost.number].state == optuna.trial.TrialState.RUNNING  # young: it may still beat
    time.sleep(3.5)
    study._storage.record_heartbeat(alive._trial_id)  # this one's worker is alive
    studies._requeue_interrupted(study)
    trials = study.trials
    assert trials[lost.number].state == optuna.trial.TrialState.FAIL
    assert trials[alive.number].state == optuna.trial.TrialState.RUNNING
    retries = [t for t in trials if studies.retry_of(t) == lost.number]
    assert len(retries) == 1 and retries[0].state == optuna.trial.TrialState.WAITING
    assert retries[0].params == lost.params
    studies._requeue_interrupted(study)  # noticed once, retried once
    assert len([t for t in study.trials if studies.retry_of(t) == lost.number]) == 1


@pytest.mark.parametrize("backend", ["sqlite", "postgres"])
def test_a_stalled_worker_whose_trial_was_retried_drops_it_and_goes_on(backend, request, tmp_path, env) -> None:
    """Alive but silent past the grace period (a stopped process, a network partition): the
    retry owns the design; the stalled worker must neither crash the study nor write rows for it."""
    name = f"stall-{backend}"
    url, stalled, storage, running = _worker_stopped_in_a_trial(name, backend, request, tmp_path, env, 2)
    try:
        time.sleep(4.5)  # past the grace period (3 heartbeats)
        optuna.storages.fail_stale_trials(optuna.load_study(study_name=name, storage=storage))  # as other workers do
    finally:
        stalled.send_signal(signal.SIGCONT)
    _, err = stalled.communicate(timeout=600)
    assert stalled.returncode == 0, err
    st = optuna.load_study(study_name=name, storage=storage)
    retry = next(t for t in st.trials if studies.retry_of(t) == running.number)
    assert st.trials[running.number].state == optuna.trial.TrialState.FAIL
    assert retry.state == optuna.trial.TrialState.COMPLETE and retry.params == running.params
    assert f"trial {running.number} was failed by another worker" in err and f"retried as trial {retry.number}" in err
    assert "Traceback" not in err
    trials, episodes = _rows(name)
    assert running.number not in set(trials["trial"]) | set(episodes["trial"])  # only the retry's rows stand
    assert set(trials["trial"]) == {retry.number} == set(episodes["trial"])
    assert not (studies.run_dir(name) / "trials" / f"{running.number:06d}").exists()


def test_unreachable_postgres_names_the_url_without_its_password(tmp_path, env) -> None:
    url = "postgresql+psycopg://roach:hunter2@127.0.0.1:1/roach"
    res = subprocess.run([sys.executable, "-m", "roach_design.cli", "study", "create", "x", "--spec",
                          str(_spec(tmp_path)), "--storage", url], capture_output=True, text=True, env=env)
    assert res.returncode == 2 and "Traceback" not in res.stderr
    assert "hunter2" not in res.stderr and "roach:***@127.0.0.1:1/roach" in res.stderr


def test_the_storage_password_never_reaches_a_file_or_the_terminal(postgres_password_url, tmp_path, env) -> None:
    from conftest import PG_SECRET

    url = postgres_password_url
    spec = _spec(tmp_path)
    cli = [sys.executable, "-m", "roach_design.cli", "study"]
    seen = []
    for args in (["create", "pw", "--spec", str(spec), "--storage", url],
                 ["run", "pw", "--trials", "1", "--storage", url, "--sampling-workers", "0"],
                 ["status", "pw", "--storage", url], ["status", "pw", "--json", "--storage", url],
                 ["report", "pw", "--out", str(tmp_path / "report"), "--storage", url],
                 ["export-best", "pw", "--out", str(tmp_path / "best"), "--storage", url]):
        res = subprocess.run(cli + args, capture_output=True, text=True, env=env, timeout=600)
        assert res.returncode == 0, res.stderr
        seen.append(res.stdout + res.stderr)
    wrong = url.replace(PG_SECRET, PG_SECRET[::-1])  # refused login: the error names the URL, not the password
    res = subprocess.run(cli + ["status", "pw", "--storage", wrong], capture_output=True, text=True, env=env)
    assert res.returncode == 2 and "secretive:***@" in res.stderr
    seen.append(res.stdout + res.stderr)
    assert not any(PG_SECRET in s or PG_SECRET[::-1] in s for s in seen)
    for root in (tmp_path / "runs", tmp_path / "report", tmp_path / "best"):
        files = [p for p in root.rglob("*") if p.is_file()]
        assert files
        for p in files:
            assert PG_SECRET.encode() not in p.read_bytes(), p
    pointer = tmp_path / "runs" / "studies" / "pw" / "storage.txt"
    assert pointer.stat().st_mode & 0o777 == 0o600
    assert pointer.read_text().strip() == url.replace(f":{PG_SECRET}", "")
    # without --storage: the password from the environment (ROACH_DESIGN_STORAGE, or libpq's PGPASSWORD)
    for extra in ({"ROACH_DESIGN_STORAGE": url}, {"PGPASSWORD": PG_SECRET}):
        res = subprocess.run(cli + ["status", "pw"], capture_output=True, text=True, env={**env, **extra})
        assert res.returncode == 0 and "1 trials" in res.stdout and PG_SECRET not in res.stdout + res.stderr, res.stderr
    res = subprocess.run(cli + ["status", "pw"], capture_output=True, text=True, env=env)
    assert res.returncode == 2 and "Traceback" not in res.stderr and PG_SECRET not in res.stderr


def _children(pid: int) -> set[int]:
    """Every live descendant of ``pid`` (from /proc), zombies left out."""
    kids, frontier = set(), {pid}
    while frontier:
        found = set()
        for d in os.listdir("/proc"):
            if not d.isdigit():
                continue
            try:
                stat = open(f"/proc/{d}/stat").read().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(stat[1]) in frontier and stat[0] != "Z":
                found.add(int(d))
        kids |= found
        frontier = found
    return kids


def _alive(pid: int) -> bool:
    try:
        return open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def test_workers_die_with_their_parent(tmp_path, env) -> None:
    studies.create("orphans", _spec(tmp_path, horizon=6.0, episodes=12))
    parent = subprocess.Popen([sys.executable, "-m", "roach_design.cli", "study", "run", "orphans", "--trials", "4",
                               "--workers", "2"], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    storage = make_storage(studies.default_storage("orphans"))
    deadline = time.time() + 300
    while time.time() < deadline:
        st = optuna.load_study(study_name="orphans", storage=storage)
        if sum(t.state == optuna.trial.TrialState.RUNNING for t in st.trials) == 2:
            break
        time.sleep(0.3)
    kids = _children(parent.pid)
    assert len(kids) >= 2
    parent.send_signal(signal.SIGKILL)
    parent.wait(timeout=30)
    deadline = time.time() + 10
    while time.time() < deadline and any(_alive(k) for k in kids):
        time.sleep(0.2)
    assert not any(_alive(k) for k in kids), "workers outlived the killed 'study run'"


def test_two_processes_never_draw_the_same_parameters(tmp_path, env) -> None:
    """Each worker's sampler is seeded by its id and by how far the study is, whatever the storage
    (SQLite here; two workers on PostgreSQL: test_two_workers_share_one_postgres_study)."""
    name = "distinct"
    spec = tmp_path / "tpe.toml"  # TPE: its startup draws are where identical seeds used to collide
    spec.write_text(_spec(tmp_path).read_text().replace('kind = "random"', 'kind = "tpe"\nn_startup_trials = 3')
                    .replace("eval_episodes = 3", "eval_episodes = 1"))
    studies.create(name, spec)
    url = studies.default_storage(name)
    procs = [_worker(name, url, 3, env) for _ in range(2)]
    for p in procs:
        _, err = p.communicate(timeout=600)
        assert p.returncode == 0, err
    st = optuna.load_study(study_name=name, storage=make_storage(url))
    done = [t for t in st.trials if t.state == optuna.trial.TrialState.COMPLETE]
    assert len(done) == 6
    drawn = [t.params["magnets.cover_m"] for t in done if not t.user_attrs.get("baseline")]
    assert len(set(drawn)) == len(drawn) == 5  # the baseline, then 5 distinct draws
    # a resumed run does not repeat the first sample of the one before
    for _ in range(2):
        res = subprocess.run([sys.executable, "-m", "roach_design.cli", "study", "run", name, "--trials", "1",
                              "--storage", url, "--no-confirm", "--sampling-workers", "0"], env=env,
                             capture_output=True, text=True, timeout=600)
        assert res.returncode == 0, res.stderr
    st = optuna.load_study(study_name=name, storage=make_storage(url))
    drawn = [t.params["magnets.cover_m"] for t in st.trials if not t.user_attrs.get("baseline")]
    assert len(set(drawn)) == len(drawn) == 7


@pytest.mark.filterwarnings("ignore:Heartbeat of storage")  # ask() outside optimize(): harmless here
@pytest.mark.parametrize("backend", ["sqlite", "postgres"])
def test_workers_never_pop_the_same_enqueued_trial(backend, request, tmp_path) -> None:
    """The baseline and every retry are enqueued trials: a worker must own the one it pops.

    On SQLite, Optuna's read-then-write pop let two workers run one enqueued trial
    (optuna/optuna#4002; seen in CI as "Cannot tell a COMPLETE trial")."""
    import threading

    url = request.getfixturevalue("postgres_url") if backend == "postgres" else f"sqlite:///{tmp_path / 'q.db'}"
    name, n, workers = f"pop-{backend}-{tmp_path.name}", 30, 4
    study = optuna.create_study(study_name=name, storage=make_storage(url))
    for i in range(n):
        study.enqueue_trial({"x": float(i)})
    popped: list[int] = []
    errors: list[BaseException] = []
    start = threading.Barrier(workers)

    def worker() -> None:
        try:
            mine = optuna.load_study(study_name=name, storage=make_storage(url))
            start.wait()
            for _ in range(n // workers + 2):
                trial = mine.ask({"x": optuna.distributions.FloatDistribution(0.0, 100.0)})
                popped.append(int(trial.params["x"]) if trial.number < n else -1)
        except BaseException as exc:  # noqa: BLE001  # reported below, in the test's thread
            errors.append(exc)

    threads = [threading.Thread(target=worker) for _ in range(workers)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=300)
    assert not errors, errors
    enqueued = [x for x in popped if x >= 0]
    assert sorted(enqueued) == list(range(n)), "an enqueued trial was run by two workers, or by none"
