"""Optuna storages with heartbeats, so a dead worker's trial is failed and retried.

A worker beats every ``heartbeat_s``; a RUNNING trial whose beat is older than
``grace_s`` (or that never beat and started longer ago) is marked FAIL by the next
worker that starts a trial, and
the retry callback enqueues it again under a new number with the same
parameters. A killed trial never wrote Parquet rows (they are written at its end), so
no trial's rows are lost or written twice. SQLite and PostgreSQL behave the same.
"""

from __future__ import annotations

import os
import re
import warnings
from datetime import datetime, timedelta

import optuna
import sqlalchemy
import sqlalchemy.orm
from optuna.storages import RDBStorage
from optuna.storages._rdb import models as _models  # the heartbeat table, for _HeartbeatStorage

from roach_design.core.errors import StudyError

try:  # Optuna >= 4.9 renamed the retry callback
    from optuna.storages import RetryHeartbeatStaleTrialCallback as _Retry
except ImportError:  # pragma: no cover
    from optuna.storages import RetryFailedTrialCallback as _Retry

# heartbeats are marked experimental in Optuna; they are what this module relies on
warnings.filterwarnings("ignore", category=optuna.exceptions.ExperimentalWarning)

HEARTBEAT_S = float(os.environ.get("ROACH_DESIGN_HEARTBEAT_S", "10"))
MAX_RETRY = 1  # a lost trial runs once more, never more (see study._requeue_interrupted)


STORAGE_ENV = "ROACH_DESIGN_STORAGE"
_SECRET_QUERY = re.compile(r"([?&](?:password|passwd|pass|sslpassword|pwd)=)[^&#]*", re.IGNORECASE)


def _split(url: str) -> tuple[str, str | None, str]:
    """(scheme://, userinfo or None, rest). The userinfo ends at the last '@' before the query, so
    a password holding an unencoded '@' is still all userinfo (and never printed) and an '@' in a
    query value (application_name=bob@lab) is not; with none before a '?', at the last '@' of all
    (a password may hold an unencoded '?' too)."""
    scheme, sep, rest = url.partition("://")
    if not sep:  # no URL at all (a driver's message): nothing before it, all of it after
        return "", None, url
    query = rest.find("?")
    at = rest.rfind("@", 0, query) if query >= 0 else -1
    at = at if at >= 0 else rest.rfind("@")
    if at < 0:
        return scheme + sep, None, rest
    return scheme + sep, rest[:at], rest[at + 1:]


def _replace_password(url: str, replacement: str | None) -> str:
    head, userinfo, rest = _split(url)
    if replacement is None:
        rest = _strip_query_secret(rest)
    else:
        rest = _SECRET_QUERY.sub(lambda m: m.group(1) + replacement, rest)
    if userinfo is None:
        return head + rest
    user, colon, _ = userinfo.partition(":")
    if not colon:
        return f"{head}{userinfo}@{rest}"
    return f"{head}{user}:{replacement}@{rest}" if replacement is not None else f"{head}{user}@{rest}"


def _strip_query_secret(rest: str) -> str:
    out = _SECRET_QUERY.sub("", rest)
    if "?" not in out and "&" in out:  # the first parameter was the password
        out = out.replace("&", "?", 1)
    return out


def redact(url: str) -> str:
    """The URL with any password shown as ***, for messages and logs."""
    return _replace_password(url, "***")


def without_password(url: str) -> str:
    """The URL with any password removed: safe to save beside a study. libpq then takes
    the password from PGPASSWORD or ~/.pgpass, or the user passes the URL again (``--storage``
    or ROACH_DESIGN_STORAGE)."""
    return _replace_password(url, None)


def has_password(url: str) -> bool:
    return without_password(url) != url


class _HeartbeatStorage(RDBStorage):
    """Optuna's RDB storage, whose staleness check also counts a trial that never beat.

    ``fail_stale_trials`` (which Optuna runs before every ask, and this project at every run's
    start) judges a trial by its last heartbeat and skips one with none: a worker killed between
    asking for a trial and its heartbeat thread's first write (milliseconds, longer while another
    connection holds SQLite's lock) left the trial RUNNING for ever and never retried (CI saw it
    once). Such a trial is stale once it started longer than the grace period ago; its start is
    the asking worker's clock (Optuna writes it so), and a live trial failed by a skewed clock is
    taken over like any stale one.
    """

    def _get_stale_trial_ids(self, study_id: int) -> list[int]:
        stale = super()._get_stale_trial_ids(study_id)
        trial = _models.TrialModel
        unbeaten = sqlalchemy.select(trial).where(
            trial.study_id == study_id, trial.state == optuna.trial.TrialState.RUNNING, ~trial.heartbeats.any())
        grace, now = timedelta(seconds=self.grace_period or 2 * self.heartbeat_interval), datetime.now()
        with sqlalchemy.orm.Session(self.engine) as session:  # the model's datetime_start is local, as a trial's
            return stale + [t.trial_id for t in session.scalars(unbeaten)
                            if t.datetime_start is not None and now - t.datetime_start > grace]


def sqlite_path(url: str) -> str | None:
    """The file of a ``sqlite:///PATH`` URL ("" or ":memory:" for an in-memory one); None for other storages."""
    if not url.startswith("sqlite:"):
        return None
    path = url.partition(":///")[2].split("?", 1)[0]
    return ":memory:" if "mode=memory" in url else path


def absolute_sqlite(url: str) -> str:
    """A relative SQLite path made absolute, so the study is found from any folder later."""
    path = sqlite_path(url)
    if not path or path == ":memory:" or os.path.isabs(path):
        return url
    start = url.index(":///") + 4  # the path follows the scheme; it may also be part of it ("sqlite:///ite")
    return url[:start] + os.path.abspath(path) + url[start + len(path):]


def make_storage(url: str, heartbeat_s: float | None = None,
                 where: str = "--storage") -> optuna.storages.BaseStorage:
    """``where`` names what the URL came from in an error (an option, a variable, a study's storage.txt)."""
    if sqlite_path(url) in ("", ":memory:"):
        raise StudyError(where, url, "a SQLite file (sqlite:///PATH) or a server URL: an in-memory database "
                                           "is gone, with every trial, when the command ends")
    beat = HEARTBEAT_S if heartbeat_s is None else heartbeat_s
    kwargs = {}
    if url.startswith("sqlite"):
        kwargs["engine_kwargs"] = {"connect_args": {"timeout": 60}}  # several local workers share the file
    elif url.startswith("postgresql"):
        kwargs["engine_kwargs"] = {"pool_pre_ping": True, "connect_args": {"connect_timeout": 5}}
    try:
        storage = _HeartbeatStorage(url, heartbeat_interval=max(1, round(beat)), grace_period=max(2, round(3 * beat)),
                             heartbeat_stale_trial_callback=_Retry(max_retry=MAX_RETRY), **kwargs)
    except ModuleNotFoundError as exc:
        raise StudyError(where, redact(url),
                          f"a storage whose driver is installed ({exc.name} is not)") from None
    except Exception as exc:  # sqlalchemy's OperationalError and friends: unreachable, refused, bad auth
        reason = str(getattr(exc, "orig", exc)).strip().splitlines()[0] if str(exc) else type(exc).__name__
        raise StudyError(where, redact(url), f"a reachable Optuna storage ({redact(reason)})") from None
    if url.startswith("sqlite"):
        _serialize_sqlite(storage.engine)
    return storage


def _serialize_sqlite(engine: sqlalchemy.engine.Engine) -> None:
    """Every SQLite transaction takes the write lock when it begins (``BEGIN IMMEDIATE``).

    Optuna reads a trial, then writes it (``SELECT ... FOR UPDATE``, which SQLite ignores):
    two workers popping the enqueued baseline both saw it WAITING, both ran it, and the
    second's tell failed with "Cannot tell a COMPLETE trial" (optuna/optuna#4002; 21 of 60
    enqueued trials popped twice by 4 workers, measured). Locking at BEGIN makes each
    read-then-write atomic, as PostgreSQL's row lock does; SQLAlchemy's recipe for pysqlite.
    """
    @sqlalchemy.event.listens_for(engine, "connect")
    def _no_implicit_begin(dbapi_connection: object, _record: object) -> None:
        dbapi_connection.isolation_level = None  # type: ignore[attr-defined]  # pysqlite begins nothing itself

    @sqlalchemy.event.listens_for(engine, "begin")
    def _begin_immediate(conn: sqlalchemy.engine.Connection) -> None:
        conn.exec_driver_sql("BEGIN IMMEDIATE")

    engine.dispose()  # connections opened while Optuna set the storage up reconnect with the above
