"""``study``: create, run, watch, report and export Optuna design studies."""

from __future__ import annotations

import json
import sys

import click
import optuna
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from roach_design.cli.common import PORT, SECONDS, TRIAL_WORKERS, TRIALS, WORKERS, Finite, out_dir_option
from roach_design.core.errors import OptionError
from roach_design.core.limits import SAMPLING_WORKERS
from search.confirm import VERDICT_TEXT, p_text
from search.report import report
from search.study import confirm, create, dashboard, export_best, run, run_dir, status, worker


@click.group()
def study() -> None:
    """Design studies: Optuna over the mechanism, results in Parquet."""


@study.command("create")
@click.argument("name")
@click.option("--spec", "spec_path", required=True, type=click.Path(dir_okay=False), help="study spec TOML")
@click.option("--storage", default=None, help="Optuna storage URL (default: SQLite under runs/studies/NAME)")
@click.option("--load-if-exists", is_flag=True, help="reuse an existing study of that name (and the same spec)")
@click.option("--replace-spec", is_flag=True, help="with --load-if-exists: take this spec although it differs")
def study_create(name, spec_path, storage, load_if_exists, replace_spec) -> None:
    """Create a study from a spec.

    The storage URL comes from --storage, else $ROACH_DESIGN_STORAGE, else a SQLite file in
    the run folder; what is saved there (storage.txt) never holds the password.
    """
    if replace_spec and not load_if_exists:  # alone it would be ignored: a new study has no spec to replace
        raise click.UsageError("--replace-spec replaces the spec of a study that exists: give it with --load-if-exists")
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    create(name, spec_path, storage, load_if_exists, replace_spec)
    click.echo(f"study {name}: run folder {run_dir(name)}")


class _Progress:
    """Live display: trials done, best so far, the current trial's stage."""

    def __init__(self, total: int) -> None:
        self.progress = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                                 TimeElapsedColumn(), transient=False)
        self.task = self.progress.add_task("starting", total=total)
        self.best = "best: -"

    def __enter__(self) -> _Progress:  # drawn only once the study is found (search.study.run enters it)
        self.progress.__enter__()
        return self

    def __exit__(self, *exc: object) -> None:
        self.progress.__exit__(*exc)

    def on_stage(self, number: int, stage: str) -> None:
        self.progress.update(self.task, description=f"trial {number}: {stage:<9}  {self.best}")

    def on_trial(self, study, trial) -> None:
        try:
            best = study.best_trials if len(study.directions) > 1 else [study.best_trial]
            self.best = "best: " + ", ".join(f"#{t.number} {t.values[0]:.1%}" for t in best[:3])
        except ValueError:
            pass
        state = trial.state.name.lower()
        value = f" {trial.values[0]:.1%}" if trial.state == optuna.trial.TrialState.COMPLETE else ""
        self.progress.console.print(f"trial {trial.number} {state}{value}"
                                    + (f" ({trial.user_attrs['fail_reason']})" if "fail_reason" in trial.user_attrs
                                       else ""))
        self.progress.advance(self.task)


def _stopped(name: str, storage: str | None) -> None:
    click.echo("stopped: the running trial is marked failed and runs again on the next 'study run'", err=True)
    _print_status(name, storage, False)
    sys.exit(130)


@study.command("run")
@click.argument("name")
@click.option("--trials", "n_trials", required=True, type=TRIALS, help="trials to run (more, on a study that has some)")
@click.option("--workers", default=1, show_default=True, type=TRIAL_WORKERS,
              help="trial processes (1: one trial at a time on both cores)")
@click.option("--timeout", type=SECONDS, default=None, help="stop starting trials after this many seconds")
@click.option("--storage", default=None)
@click.option("--confirm/--no-confirm", "do_confirm", default=True, show_default=True,
              help="end by confirming the top designs and the baseline on fresh seeds")
@click.option("--sampling-workers", default=None, type=WORKERS,
              help=f"sampling processes per trial and confirmation (default {SAMPLING_WORKERS}; 0: in-process; "
                   "with --workers above 1 each trial samples in its own process)")
def study_run(name, n_trials, workers, timeout, storage, do_confirm, sampling_workers) -> None:
    """Run trials with a live progress display, then confirm; resumes a study where it stopped."""
    if workers > 1 and sampling_workers:
        raise OptionError("--sampling-workers", sampling_workers,
                          f"0 or none with --workers {workers} (each trial process samples in itself)")
    sampling = SAMPLING_WORKERS if sampling_workers is None else sampling_workers
    optuna.logging.set_verbosity(optuna.logging.ERROR)  # the progress display reports each trial
    prog = _Progress(n_trials) if workers <= 1 else None
    try:
        run(name, n_trials, workers, timeout, storage, prog, sampling)
        if do_confirm:
            _confirm(name, storage, sampling)
    except KeyboardInterrupt:
        _stopped(name, storage)
    _print_status(name, storage, False)


def _confirm(name: str, storage: str | None, sampling_workers: int) -> None:
    with Progress(TextColumn("{task.description}"), TimeElapsedColumn(), transient=True) as p:
        task = p.add_task("confirming")
        confirm(name, storage, sampling_workers,
                on_stage=lambda n, s: p.update(task, description=f"confirming trial {n}: {s}"))


@study.command("confirm")
@click.argument("name")
@click.option("--storage", default=None)
@click.option("--sampling-workers", default=SAMPLING_WORKERS, show_default=True, type=WORKERS,
              help="sampling processes per design (0: in-process)")
def study_confirm(name, storage, sampling_workers) -> None:
    """Re-run the top designs and the baseline on fresh seeds and fine-tune seeds (spec [confirm])."""
    optuna.logging.set_verbosity(optuna.logging.ERROR)
    _confirm(name, storage, sampling_workers)
    _print_status(name, storage, False)


@study.command("worker")
@click.argument("name")
@click.option("--storage", default=None, help="the study's storage URL (e.g. postgresql+psycopg://...)")
@click.option("--trials", "n_trials", type=TRIALS, default=None, help="trials for this worker (default: until stopped)")
@click.option("--timeout", type=SECONDS, default=None)
@click.option("--sampling-workers", default=0, show_default=True, type=WORKERS,
              help="sampling processes per trial (0: in-process)")
@click.option("--heartbeat", "heartbeat_s", type=Finite(0.5, 3600.0), default=None,
              help="seconds between heartbeats (default 10)")
def study_worker(name, storage, n_trials, timeout, sampling_workers, heartbeat_s) -> None:
    """One worker of a distributed study: start as many as you like, on any machines."""
    try:
        worker(name, storage, n_trials, timeout, sampling_workers, heartbeat_s)
    except KeyboardInterrupt:
        _stopped(name, storage)


def _print_status(name, storage, as_json) -> None:
    s = status(name, storage)
    if as_json:
        click.echo(json.dumps(s, default=str))
        return
    click.echo(f"study {name} ({s['storage']}): {s['trials']} trials " + ", ".join(f"{k.lower()} {v}"
                                                                                  for k, v in s["states"].items()))
    b = s.get("best")
    if b and "confirmed_success_rate" in b:
        ci, base, d = b["confirmed_ci95"], s["baseline"], s["improvement_ci95"]
        click.echo(f"  confirmed best #{b['trial']}{' (the baseline)' if b['is_baseline'] else ''}: success "
                   f"{b['confirmed_success_rate']:.1%} (95% CI {ci[0]:.1%} to {ci[1]:.1%}) over "
                   f"{b['confirmed_episodes']} fresh episodes (screening {b['screening_success_rate']:.1%})")
        bci = base["confirmed_ci95"]
        click.echo(f"  baseline #{base['trial']}: {base['confirmed_success_rate']:.1%} (95% CI {bci[0]:.1%} to "
                   f"{bci[1]:.1%}) on the same episodes")
        verdict = VERDICT_TEXT[s["verdict"]]
        if b["is_baseline"]:
            click.echo("  the baseline itself is the best confirmed design")
        else:
            click.echo(f"  best - baseline: {s['improvement']:+.1%} (paired 95% CI {d[0]:+.1%} to {d[1]:+.1%}, "
                       f"{p_text(s['mcnemar_p'], s['holm_p'], s['compared'])}): {verdict}")
        for a in s["against_baseline"]:
            click.echo(f"  trial #{a['trial']} - baseline: {a['difference']:+.1%} (paired 95% CI {a['ci95'][0]:+.1%} "
                       f"to {a['ci95'][1]:+.1%}, {p_text(a['mcnemar_p'], a['holm_p'], s['compared'])})")
    elif b:
        ci = b["screening_ci95"] or [float("nan")] * 2
        click.echo(f"  best screened #{b['trial']} (not confirmed): {b['screening_success_rate']:.1%} "
                   f"(95% CI {ci[0]:.1%} to {ci[1]:.1%}); 'study confirm {name}' decides")
    if b:
        for k, v in b["params"].items():
            click.echo(f"      {k} = {v:.4g}" if isinstance(v, float) else f"      {k} = {v}")
    if "importances" in s:
        click.echo("  parameter importance:")
        for k, v in s["importances"].items():
            click.echo(f"      {k:<32} {v:.3f}")
    for f in s.get("failures", []):
        click.echo(f"  failed #{f['trial']}: {f['reason']}")


@study.command("status")
@click.argument("name")
@click.option("--storage", default=None)
@click.option("--json", "as_json", is_flag=True)
def study_status(name, storage, as_json) -> None:
    """Trials by state, the best trial and its interval, parameter importances."""
    _print_status(name, storage, as_json)


@study.command("dashboard")
@click.argument("name")
@click.option("--port", default=8080, show_default=True, type=PORT)
@click.option("--storage", default=None)
def study_dashboard(name, port, storage) -> None:
    """optuna-dashboard on 127.0.0.1 with the trials' artifacts."""
    dashboard(name, port, storage,
              ready=lambda: click.echo(f"optuna-dashboard for {name} on http://127.0.0.1:{port}/ (Ctrl-C to stop)"))


@study.command("report")
@click.argument("name")
@out_dir_option()
@click.option("--storage", default=None)
def study_report(name, out_dir, storage) -> None:
    """History, importances, slices, Pareto front (PNG + HTML), success per parameter, best render."""
    files = report(name, out_dir, storage)
    click.echo(f"report: {files['index']} ({len(files)} files)")


@study.command("export-best")
@click.argument("name")
@out_dir_option()
@click.option("--storage", default=None)
def study_export_best(name, out_dir, storage) -> None:
    """The best design's scene.xml, design.toml, build_sheet.md, policy and evaluation."""
    folders = export_best(name, out_dir, storage)
    for folder in folders:
        click.echo(f"exported {folder}")
    ev = json.loads((folders[0] / "evaluation.json").read_text())
    if ev["confirmed"]["baseline"]:
        click.echo("the best confirmed design is the baseline itself")
    else:
        lo, hi = ev["improvement_ci95"]
        click.echo(f"best - baseline: {ev['improvement']:+.1%} (paired 95% CI {lo:+.1%} to {hi:+.1%}, "
                   f"{p_text(ev['mcnemar_p'], ev['holm_p'], ev['compared'])}): {VERDICT_TEXT[ev['verdict']]}"
                   + ("" if ev["verdict"] == "better" else f"; the baseline is exported beside it, {folders[1]}"))
