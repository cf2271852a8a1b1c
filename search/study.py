"""Study lifecycle: create, run (with progress), status, export of the best designs."""

from __future__ import annotations

import contextlib
import json
import multiprocessing as mp
import os
import re
import shutil
import sys
import tempfile
import time
import tomllib
import zlib
from collections.abc import Callable, Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

import optuna

from mjcf_builder.export import export_design
from roach_design.core.errors import StudyError, UserError
from roach_design.core.limits import SAMPLING_WORKERS
from roach_design.core.process import die_with_parent
from search.confirm import COMPARISON_KEYS, CONFIRM_ATTR, evidence_lines, run_confirmation
from search.confirm import summary as confirmation_summary
from search.objective import Objective, TrialFailed, TrialTakenOver, retry_of, trial_dir
from search.spec import StudySpec, load_spec, parse_spec, task_lines
from search.storage import STORAGE_ENV, absolute_sqlite, make_storage, redact, sqlite_path, without_password
from search.store import ResultStore

RUNS_ENV = "ROACH_DESIGN_RUNS"
NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")


@contextlib.contextmanager
def temporary_runs() -> Iterator[Path]:
    """Point the run folder at a throw-away directory (benchmarks), then restore it."""
    with tempfile.TemporaryDirectory() as tmp:
        old = os.environ.get(RUNS_ENV)
        os.environ[RUNS_ENV] = tmp
        try:
            yield Path(tmp)
        finally:
            if old is None:
                os.environ.pop(RUNS_ENV, None)
            else:
                os.environ[RUNS_ENV] = old


def runs_root() -> Path:
    return Path(os.environ.get(RUNS_ENV, "runs")) / "studies"


def run_dir(name: str) -> Path:
    return runs_root() / name


def study_folder(study: optuna.Study, name: str) -> Path:
    """Where a study's rows, trials and confirmations live: $ROACH_DESIGN_RUNS's folder when it is
    set, else the one ``create`` recorded when it is on this machine (a command run from another
    folder with --storage adds to the study's own results instead of starting a second set),
    else ./runs/studies/NAME (a worker on another machine keeps its rows there)."""
    recorded = study.user_attrs.get("run_dir")
    if not os.environ.get(RUNS_ENV) and recorded and Path(recorded).is_dir():
        return Path(recorded)
    return run_dir(name)


def default_storage(name: str) -> str:
    return f"sqlite:///{(run_dir(name) / 'study.db').resolve()}"


def _check_name(name: str) -> None:
    if not NAME_RE.match(name):
        raise StudyError("NAME", name, "letters, digits, '.', '_' or '-' (up to 64), starting with a letter or digit")


def _storage(name: str, storage: str | None) -> str:
    return _storage_from(name, storage)[0]


def _storage_from(name: str, storage: str | None) -> tuple[str, str]:
    """(URL, where it came from): --storage, else $ROACH_DESIGN_STORAGE, else the study's
    storage.txt (saved without its password), else the SQLite file in the run folder."""
    if storage:
        return storage, "--storage"
    if os.environ.get(STORAGE_ENV):
        return os.environ[STORAGE_ENV], f"${STORAGE_ENV}"
    pointer = run_dir(name) / "storage.txt"
    return (pointer.read_text().strip(), str(pointer)) if pointer.exists() else (default_storage(name), "--storage")


def _write_private(path: Path, text: str) -> None:
    """A file only its owner reads (0600), written whole or not at all."""
    tmp = path.with_name(f".{path.name}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.replace(tmp, path)


def _check_database(url: str, where: str = "--storage") -> None:
    """A missing or empty SQLite file is an error: opening it would silently write a new,
    empty study's tables into it."""
    path = sqlite_path(url)
    if not path or path == ":memory:":  # a server, or in-memory (which make_storage refuses)
        return
    if not Path(path).is_file():
        raise StudyError(where, url, f"an existing study database ({path} is missing; 'study create' "
                                     "makes a new study)")
    if Path(path).stat().st_size == 0:
        raise StudyError(where, url, f"a study database ({path} is empty, 0 bytes: no study 'study create' made; "
                                     "left as it is)")


def spec_diff(old: str, new: str) -> list[str]:
    """What changed between two spec texts, one ``key: old -> new`` line per value."""
    def flat(text: str) -> dict[str, Any]:
        out: dict[str, Any] = {}

        def walk(prefix: str, v: Any) -> None:
            if isinstance(v, dict):
                for k, vv in v.items():
                    walk(f"{prefix}.{k}" if prefix else k, vv)
            else:
                out[prefix] = v
        walk("", tomllib.loads(text))
        return out

    a, b = flat(old), flat(new)
    return [f"{k}: {a.get(k, '(unset)')!r} -> {b.get(k, '(unset)')!r}" for k in sorted(set(a) | set(b))
            if a.get(k, "(unset)") != b.get(k, "(unset)")]


def _check_base_policy(spec: StudySpec) -> None:
    """The spec's base policy loaded whole, so a broken one is refused before any work, by its field."""
    from policies.checkpoint import check  # lazy: torch only for the commands that use the policy

    try:
        check(spec.base_policy_dir, "study.base_policy")
    except UserError as exc:
        raise StudyError("study.base_policy", spec.base_policy, exc.allowed) from None


def create(name: str, spec_path: str | Path, storage: str | None = None, load_if_exists: bool = False,
           replace_spec: bool = False) -> optuna.Study:
    _check_name(name)
    spec = load_spec(spec_path)
    _check_base_policy(spec)
    # the study's own storage.txt, where one exists: a re-create without --storage reopens that
    # study instead of starting an empty one in the default file and repointing storage.txt at it
    url, where = _storage_from(name, storage)
    url = absolute_sqlite(url)
    folder = run_dir(name)
    made = not folder.exists()
    folder.mkdir(parents=True, exist_ok=True)  # the SQLite default lives in it
    try:
        store = make_storage(url, where=where)  # unreachable or refused: an error before anything is written
    except UserError:
        if made and not any(folder.iterdir()):
            folder.rmdir()  # nor an empty run folder left behind
        raise
    existing = {s.study_name for s in optuna.get_all_study_summaries(storage=store)}
    if name in existing:
        if not load_if_exists:
            raise StudyError("NAME", name, "a new study name (it exists; pass --load-if-exists to reuse it)")
        old = optuna.load_study(study_name=name, storage=store)
        _check_same_spec(old, spec, str(spec_path), replace_spec)
    study = optuna.create_study(study_name=name, storage=store, directions=spec.directions,
                                sampler=spec.make_sampler(), pruner=spec.make_pruner(), load_if_exists=True)
    study.set_user_attr("spec_toml", spec.source)
    study.set_user_attr("run_dir", str(folder.resolve()))
    set_metric_names(study, spec)
    if not study.get_trials(deepcopy=False):  # the baseline is the first trial, screened like any other
        study.enqueue_trial(spec.baseline_params(), user_attrs={"baseline": True})
    (folder / "spec.toml").write_text(spec.source)
    _write_private(folder / "storage.txt", without_password(url) + "\n")
    return study


def _in_any_order(spec: StudySpec) -> StudySpec:
    """The spec with [space]'s fields by name: the order they are written in is not the search's."""
    return replace(spec, space=tuple(sorted(spec.space, key=lambda p: p.path)))


def _check_same_spec(study: optuna.Study, spec: StudySpec, where: str, replace_spec: bool) -> None:
    """--load-if-exists keeps the study's spec; a different one is refused with what differs."""
    old_text = study.user_attrs.get("spec_toml", "")
    if not old_text or _in_any_order(parse_spec(old_text)) == _in_any_order(spec):
        return
    changes = spec_diff(old_text, spec.source)
    if not replace_spec:
        raise StudyError("--spec", where, "the spec this study was created with, or --replace-spec to replace it; "
                                          "changed: " + "; ".join(changes))
    old = parse_spec(old_text)
    if _in_any_order(old).space != _in_any_order(spec).space and study.get_trials(deepcopy=False):
        raise StudyError("--spec", where, "the same [space] as the study's trials were drawn from (changed: "
                                          + "; ".join(c for c in changes if c.startswith("space.")) + "); "
                                          "create a new study for a new search space")
    if old.directions != spec.directions:
        raise StudyError("--spec", where, "the same objectives (Optuna fixes a study's directions)")


def set_metric_names(study: optuna.Study, spec: StudySpec) -> None:
    """Names the dashboard shows instead of "Objective 0"."""
    names = ["success_rate"] + ([spec.secondary_objective] if spec.secondary_objective else [])
    study.set_metric_names(names)


def load(name: str, storage: str | None = None, heartbeat_s: float | None = None) -> tuple[optuna.Study, StudySpec]:
    _check_name(name)
    url, where = _storage_from(name, storage)
    if storage is None and not os.environ.get(STORAGE_ENV) and not (run_dir(name) / "storage.txt").exists():
        raise StudyError("NAME", name, f"an existing study (no run folder {run_dir(name)}; 'study create' first)")
    _check_database(url, where)
    store = make_storage(url, heartbeat_s, where)
    if name not in {s.study_name for s in optuna.get_all_study_summaries(storage=store)}:
        raise StudyError("NAME", name, f"an existing study in {redact(url)} (create it with 'study create')")
    study0 = optuna.load_study(study_name=name, storage=store)
    spec = parse_spec(study0.user_attrs["spec_toml"])
    study = optuna.load_study(study_name=name, storage=store, sampler=spec.make_sampler(), pruner=spec.make_pruner())
    return study, spec


def _optimize(name: str, storage: str | None, n_trials: int, timeout: float | None, sampling_workers: int,
              worker_id: str, on_stage: Any = None, callbacks: list[Any] | None = None,
              heartbeat_s: float | None = None) -> None:
    study, spec = load(name, storage, heartbeat_s)
    # a sampler of its own: seeded by this worker and by how far the study is, so two
    # processes never draw the same parameters and a resumed run does not repeat its first
    study.sampler = spec.make_sampler(zlib.crc32(worker_id.encode()) * 100_003 + len(study.trials))
    _check_base_policy(spec)  # a base policy broken since 'create' stops the study before any trial
    objective = Objective(spec, study_folder(study, name), sampling_workers, worker_id, on_stage)
    _requeue_interrupted(study, objective.store)
    start = time.monotonic()
    while True:  # again after a trial another worker took over, until this worker's share is done
        left = None if n_trials is None else n_trials - objective.calls
        wait = None if timeout is None else timeout - (time.monotonic() - start)
        if (left is not None and left <= 0) or (wait is not None and wait <= 0):
            return
        try:
            study.optimize(objective, n_trials=left, timeout=wait, catch=(TrialFailed,),
                           callbacks=[objective.told, *(callbacks or [])], gc_after_trial=True)
            return
        except (ValueError, TrialTakenOver) as exc:  # Optuna's tell: "Cannot tell a FAIL trial"
            lost = objective.taken_over(study, exc)
            if lost is None:
                raise
            retry = next((t.number for t in study.get_trials(deepcopy=False) if retry_of(t) == lost), None)
            print(f"{worker_id}: trial {lost} was failed by another worker while this one ran it (its heartbeat "
                  "went stale: this process stalled or lost the storage for longer than the grace period)"
                  + (f" and retried as trial {retry}" if retry is not None else "")
                  + "; this worker dropped its result and goes on", file=sys.stderr)




def fail_reason(t: optuna.trial.FrozenTrial, retried_as: int | None = None) -> str:
    """Why a trial failed, never empty: its own reason, else how it stopped."""
    again = f"; retried as trial {retried_as}" if retried_as is not None else ""
    if t.user_attrs.get("fail_reason"):
        return t.user_attrs["fail_reason"] + again
    return "its worker stopped without finishing it (killed, or its heartbeat was lost)" + again


def _requeue_interrupted(study: optuna.Study, store: ResultStore | None = None) -> None:
    """A trial stopped by Ctrl-C or a lost worker runs once more, whoever notices first.

    Optuna's heartbeat callback retries a stale trial once (``max_retry=1``); this takes
    the FAIL trials that neither it nor an earlier run retried, and that are not retries
    themselves, so no design runs more than twice and none's reason is lost. Two workers
    noticing at once both enqueue: the objective runs the first retry and fails the other.
    A retried trial's rows in ``store`` go: one killed after its rows were written but
    before Optuna recorded its end would otherwise stand beside its retry's.
    """
    optuna.storages.fail_stale_trials(study)  # RUNNING trials whose worker is gone: the callback retries them now
    trials = study.get_trials(deepcopy=False)
    retried = {retry_of(t) for t in trials} - {None}
    again = [t for t in trials if t.state == optuna.trial.TrialState.FAIL and t.params
             and (t.user_attrs.get("interrupted") or not t.user_attrs.get("fail_reason"))
             and t.number not in retried and retry_of(t) is None]
    for t in again:  # the retry is the same design: the baseline stays the baseline
        study.enqueue_trial(t.params, user_attrs={"retry_of": t.number, "baseline": bool(t.user_attrs.get("baseline"))})
    for n in sorted(retried | {t.number for t in again}) if store is not None else ():
        if trials[n].state == optuna.trial.TrialState.FAIL:
            store.drop_trial(n)


def worker(name: str, storage: str | None, n_trials: int | None, timeout: float | None = None,
           sampling_workers: int = 0, heartbeat_s: float | None = None, worker_id: str | None = None) -> None:
    """One of any number of workers on any machines, all pointed at one storage."""
    import socket

    import torch

    torch.set_num_threads(1)
    optuna.logging.set_verbosity(optuna.logging.ERROR)
    _optimize(name, storage, n_trials, timeout, sampling_workers, worker_id or f"{socket.gethostname()}-{os.getpid()}",
              heartbeat_s=heartbeat_s)


def _worker_main(name: str, storage: str | None, n_trials: int, timeout: float | None, worker_id: str) -> None:
    die_with_parent()
    try:
        worker(name, storage, n_trials, timeout, worker_id=worker_id)
    except UserError as exc:  # one line, and the parent stops the other workers
        print(f"error: {exc}", file=sys.stderr)
        sys.exit(2)
    except KeyboardInterrupt:
        sys.exit(130)


def run(name: str, n_trials: int, workers: int = 1, timeout: float | None = None, storage: str | None = None,
        progress: Any = None, sampling_workers: int = SAMPLING_WORKERS) -> optuna.Study:
    """Run trials. One worker: trials in turn, each sampling on both cores. K workers: K
    processes, each running whole trials in-process, sharing the study's storage.
    ``progress`` (one worker) is a context (its display, entered once the study is found)
    with ``on_stage`` and ``on_trial``."""
    study, _ = load(name, storage)  # fail early on a bad name or storage
    if workers <= 1:
        callbacks = [progress.on_trial] if progress else []
        with progress or contextlib.nullcontext():
            _optimize(name, storage, n_trials, timeout, sampling_workers, "main",
                      progress.on_stage if progress else None, callbacks)
    else:
        ctx = mp.get_context("spawn")
        shares = [n_trials // workers + (1 if i < n_trials % workers else 0) for i in range(workers)]
        procs = [ctx.Process(target=_worker_main, args=(name, storage, n, timeout, f"worker-{i}"))
                 for i, n in enumerate(shares) if n]
        for p in procs:
            p.start()
        try:
            _join_all(procs)
        finally:
            for p in procs:  # Ctrl-C or an error here: no worker outlives this process
                if p.is_alive():
                    p.terminate()
                p.join()
    return load(name, storage)[0]


def _join_all(procs: list[Any]) -> None:
    """Wait for every worker; the first that fails stops the study."""
    alive = list(procs)
    while alive:
        for p in list(alive):
            p.join(timeout=0.2)
            if p.exitcode is None:
                continue
            alive.remove(p)
            if p.exitcode != 0:
                raise StudyError("study run", f"worker exit code {p.exitcode}",
                                 "workers that finish their trials (its error is printed above)")


def confirm(name: str, storage: str | None = None, sampling_workers: int = SAMPLING_WORKERS,
            on_stage: Any = None) -> dict[str, Any]:
    """Confirm the top-k screened designs and the baseline on fresh seeds (see search.confirm)."""
    study, spec = load(name, storage)
    _check_base_policy(spec)
    try:
        out = run_confirmation(study, spec, study_folder(study, name), sampling_workers, on_stage)
    except ValueError as exc:
        raise StudyError("NAME", name, str(exc)) from None
    return out  # type: ignore[return-value]


def status(name: str, storage: str | None = None) -> dict[str, Any]:
    study, spec = load(name, storage)
    trials = study.get_trials(deepcopy=False)
    states: dict[str, int] = {}
    for t in trials:
        states[t.state.name] = states.get(t.state.name, 0) + 1
    out: dict[str, Any] = {"study": name, "storage": redact(_storage(name, storage)), "trials": len(trials),
                           "states": states, "directions": spec.directions}
    complete = [t for t in trials if t.state == optuna.trial.TrialState.COMPLETE]
    confirmed = confirmation_summary(study)
    if confirmed:  # the result: confirmed on fresh seeds, compared with the baseline on the same episodes
        b, base = confirmed["best"], confirmed["baseline"]
        out["best"] = {"trial": b["trial"], "params": b["params"], "is_baseline": b["baseline"],
                       "screening_success_rate": b["screening_success_rate"],
                       "confirmed_success_rate": b["success_rate"], "confirmed_episodes": b["episodes"],
                       "confirmed_ci95": b["ci95"],
                       **{f"confirmed_{k}": b[k] for k in ("finetune_iterations", "finetune_batch_actions") if k in b}}
        out["baseline"] = {"trial": base["trial"], "params": base["params"],
                           "confirmed_success_rate": base["success_rate"], "confirmed_episodes": base["episodes"],
                           "confirmed_ci95": base["ci95"]}
        out.update({k: confirmed[k] for k in COMPARISON_KEYS})
        out["against_baseline"] = confirmed["against_baseline"]
        out["confirmed"] = [{"trial": c["trial"], "baseline": c["baseline"], "success_rate": c["success_rate"],
                             "ci95": c["ci95"], "screening_success_rate": c["screening_success_rate"]}
                            for c in confirmed["confirmed"]]
    elif complete:
        t = max(complete, key=lambda t: (t.values[0], -t.number))
        out["best"] = {"trial": t.number, "params": t.params, "confirmed": False,
                       "screening_success_rate": t.values[0], "screening_ci95": t.user_attrs.get("success_ci95")}
    if complete:
        out["screening"] = [{"trial": t.number, "values": t.values, "success_ci95": t.user_attrs.get("success_ci95"),
                             "baseline": bool(t.user_attrs.get("baseline")), "params": t.params}
                            for t in sorted(complete, key=lambda t: (-t.values[0], t.number))[:10]]
    if complete and len(spec.directions) > 1:
        out["pareto"] = [{"trial": t.number, "values": t.values, "params": t.params}
                         for t in _best_trials(study, spec)]
    if len(complete) >= 2 and len(spec.directions) == 1:
        try:
            out["importances"] = dict(optuna.importance.get_param_importances(study))
        except (RuntimeError, ValueError) as exc:  # e.g. every trial scored the same
            out["importances_note"] = str(exc)
    failed = [t for t in trials if t.state == optuna.trial.TrialState.FAIL]
    if failed:
        retries = {retry_of(t): t.number for t in trials if retry_of(t) is not None}
        out["failures"] = [{"trial": t.number, "reason": fail_reason(t, retries.get(t.number))} for t in failed]
    return out


def _best_trials(study: optuna.Study, spec: StudySpec) -> list[optuna.trial.FrozenTrial]:
    if len(spec.directions) == 1:
        return [study.best_trial]
    return sorted(study.best_trials, key=lambda t: t.number)


def export_best(name: str, out_dir: str | Path, storage: str | None = None) -> list[Path]:
    """The best confirmed design (and, with a cost objective, each Pareto-optimal screened one):
    MJCF, design, build sheet, policy, evaluation. When the best is not shown better than the
    baseline, the baseline goes beside it (``baseline/``): the builder gets both, and the sheets
    say that the evidence does not separate them. Everything is checked before anything is written."""
    study, spec = load(name, storage)
    confirmed = confirmation_summary(study)
    if confirmed is None:
        raise StudyError("NAME", name, "a confirmed study ('study confirm NAME' first: screening alone is not a "
                                       "result)")
    out = Path(out_dir)
    best_c, base_c = confirmed["best"], confirmed["baseline"]
    records = study.user_attrs[CONFIRM_ATTR]
    comparison = {k: confirmed[k] for k in COMPARISON_KEYS}
    jobs = [(out, spec.design(best_c["params"]), Path(best_c["policy"]),
             {"confirmed": best_c, "baseline": base_c, **comparison},
             evidence_lines(confirmed, records, name, spec.confirm_finetune_seeds, "best"))]
    if not best_c["baseline"] and confirmed["verdict"] != "better":
        jobs.append((out / "baseline", spec.design(base_c["params"]), Path(base_c["policy"]),
                     {"confirmed": base_c, "best": best_c, **comparison},
                     evidence_lines(confirmed, records, name, spec.confirm_finetune_seeds, "baseline")))
    for t in _best_trials(study, spec) if len(spec.directions) > 1 else []:
        jobs.append((out / "pareto" / f"trial-{t.number:06d}", spec.design(dict(t.params)),
                     trial_dir(study_folder(study, name), t.number) / "policy",
                     {"trial": t.number, "values": t.values, **t.user_attrs}, None))
    for _, _, src, _, _ in jobs:
        if not (src / "weights.npz").is_file():
            raise StudyError("NAME", name, f"a study that keeps the policies it exports ({src} is missing; the "
                                           "design alone: 'export-mjcf' with its parameters)")
    stale = out / "baseline"
    if stale not in [j[0] for j in jobs] and (stale / "evaluation.json").is_file():
        shutil.rmtree(stale)  # an earlier export's baseline: kept, it would claim a comparison this one does not make
    for folder, design, src, evaluation, evidence in jobs:
        export_design(spec.conditions(design)[0], folder, (evidence or []) + task_lines(spec, design))
        shutil.copytree(src, folder / "policy", dirs_exist_ok=True)
        (folder / "evaluation.json").write_text(json.dumps(evaluation, indent=2, default=str) + "\n")
    return [j[0] for j in jobs]


def dashboard(name: str, port: int = 8080, storage: str | None = None,
              ready: Callable[[], None] | None = None) -> None:
    """optuna-dashboard on the study's storage, on 127.0.0.1 only, with its artifacts;
    ``ready`` runs once the study and port are checked, just before the server starts."""
    import socket

    from optuna.artifacts import FileSystemArtifactStore
    from optuna_dashboard import run_server

    study, _ = load(name, storage)
    with socket.socket() as probe:  # a port in use is an error now, not a traceback from the server
        try:
            probe.bind(("127.0.0.1", port))
        except OSError as exc:
            raise StudyError("--port", port, f"a free port on 127.0.0.1 ({exc.strerror})") from None
    store = FileSystemArtifactStore(str(study_folder(study, name) / "artifacts"))
    if ready:
        ready()
    run_server(_storage(name, storage), host="127.0.0.1", port=port, artifact_store=store)
