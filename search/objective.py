"""One Optuna trial: design -> model -> fine-tune -> evaluation -> value, attributes, files."""

from __future__ import annotations

import shutil
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import optuna
from optuna.artifacts import FileSystemArtifactStore, upload_artifact
from optuna_dashboard import save_note

from mjcf_builder.export import add_evidence, export_design
from roach_design.core.errors import DesignError, StudyError, UserError
from roach_design.core.limits import SAMPLING_WORKERS
from roach_design.evaluation.evaluate import episodes_table, evaluate
from roach_design.sim.sampling import Sampler
from roach_design.sim.tasks import env_config_for
from search.spec import StudySpec, secondary_value, task_lines
from search.store import ResultStore, machine_columns

UNSTABLE_LIMIT = 0.5  # a design whose episodes blow up more often than this has failed


class TrialFailed(RuntimeError):
    """A design that cannot be built or simulated; the study records it and goes on."""


class TrialTakenOver(RuntimeError):
    """Another worker failed this worker's trial and retried it: its heartbeat went stale
    while the worker was alive (a stalled machine, a network partition longer than the
    grace period). The retry owns the design now; this worker drops its result and goes on."""


def retry_of(t: optuna.trial.FrozenTrial) -> int | None:
    """The trial this one retries: after a lost heartbeat (Optuna's callback) or a Ctrl-C (ours)."""
    n = t.system_attrs.get("failed_trial", t.user_attrs.get("retry_of"))
    return int(n) if n is not None else None


def trial_dir(run_dir: Path, number: int) -> Path:
    """A trial's working folder in a study's run folder (design, policy, pictures)."""
    return run_dir / "trials" / f"{number:06d}"


class _TrialArtifacts:
    """The study's artifact store, remembering the files written but not yet recorded on a
    trial: Optuna writes an artifact's file before it records it, so a trial taken over
    between the two would leave a file that no trial names."""

    def __init__(self, root: Path) -> None:
        self.store, self.unrecorded = FileSystemArtifactStore(str(root)), set[str]()

    def upload(self, trial: optuna.Trial, path: Path) -> None:
        self.unrecorded.discard(upload_artifact(artifact_store=self, file_path=str(path), study_or_trial=trial))

    def write(self, artifact_id: str, content_body: Any) -> None:
        self.unrecorded.add(artifact_id)
        self.store.write(artifact_id, content_body)

    def remove_unrecorded(self) -> None:
        while self.unrecorded:
            self.store.remove(self.unrecorded.pop())


def _outcome_columns(summary: dict[str, Any]) -> dict[str, float]:
    return {f"outcome_{k.lower().replace(' ', '_')}": v for k, v in summary["outcome_fractions"].items()}


def trial_note(s: dict[str, Any], seed: int, timings: dict[str, float]) -> str:
    """The trial's result as the dashboard shows it beside the trial: value, interval, outcomes."""
    lo, hi = s["success_ci95"]
    lines = [f"**success {s['success_rate']:.1%}** (95% Wilson interval {lo:.1%} to {hi:.1%}) over "
             f"{s['episodes']} episodes, seed {seed}", "", "| outcome | fraction |", "| --- | --- |"]
    lines += [f"| {k} | {v:.1%} |" for k, v in s["outcome_fractions"].items()]
    lines += ["", f"fine-tune {timings['finetune_s']:.0f} s, evaluation {timings['eval_s']:.0f} s"]
    return "\n".join(lines)


def screening_evidence(s: dict[str, Any], seed: int, iterations: int, batch_actions: int,
                       study_name: str) -> list[str]:
    """A trial's build sheet (shown in the dashboard) says what its number is: a screen."""
    lo, hi = s["success_ci95"]
    tuned = (f"after a fine-tune of {iterations} x {batch_actions:,} actions with one fine-tune seed"
             if iterations else "zero-shot (the base policy, not fine-tuned)")
    return [f"## Evidence (study `{study_name}`, screening only)", "",
            f"Screening: success {s['success_rate']:.1%} (95% Wilson {lo:.1%} to {hi:.1%}) over {s['episodes']} "
            f"episodes of seed {seed}, {tuned}. Screening ranks designs; it is not a result: a design is shown "
            f"better than the baseline only by `roach-design study confirm {study_name}` on fresh seeds, and "
            f"`roach-design study export-best {study_name}` exports the confirmed best with that evidence."]


class Objective:
    def __init__(self, spec: StudySpec, run_dir: str | Path, sampling_workers: int = SAMPLING_WORKERS,
                 worker_id: str = "main", on_stage: Callable[[int, str], None] | None = None) -> None:
        self.spec, self.run_dir = spec, Path(run_dir)
        self.sampling_workers, self.worker_id = sampling_workers, worker_id
        self.store = ResultStore(self.run_dir / "results")
        self.artifacts = _TrialArtifacts(self._mkdir(self.run_dir / "artifacts"))
        self.on_stage = on_stage or (lambda n, s: None)
        self.calls = 0  # trials this worker started, finished or not (its share of --trials)
        self._current: int | None = None  # the trial this worker runs or ran last
        self._told: int | None = None  # the last trial Optuna told for this worker
        self._raised: BaseException | None = None  # the error the current trial ended with

    @staticmethod
    def _mkdir(p: Path) -> Path:
        p.mkdir(parents=True, exist_ok=True)
        return p

    def __call__(self, trial: optuna.Trial) -> float | tuple[float, float]:
        self.calls += 1
        self._current, self._raised = trial.number, None
        try:
            return self._run(trial)
        except optuna.exceptions.UpdateFinishedTrialError:  # the storage refused a write: no longer ours
            raise TrialTakenOver(f"trial {trial.number}") from None
        except BaseException as exc:  # this trial's own end, which Optuna tells and re-raises
            self._raised = exc
            raise

    def told(self, study: optuna.Study, trial: optuna.trial.FrozenTrial) -> None:
        """Optuna's callback after it told a trial's end: this worker finished that one itself."""
        self._told = trial.number

    def taken_over(self, study: optuna.Study, exc: BaseException) -> int | None:
        """This worker's last trial, if ``exc`` is not the trial's own error and the storage shows
        the trial ended without this worker telling it (another worker failed it); its rows and
        its working folder are removed, so only the retry's stand, and so is any artifact file it
        wrote that the trial does not name (those recorded before the take-over stay with it)."""
        number = self._current
        if number is None or exc is self._raised or self._told == number:
            return None
        if not study.get_trials(deepcopy=False)[number].state.is_finished():
            return None
        self.store.drop_trial(number)
        shutil.rmtree(trial_dir(self.run_dir, number), ignore_errors=True)
        self.artifacts.remove_unrecorded()
        return number

    def _run(self, trial: optuna.Trial) -> float | tuple[float, float]:
        # lazy: torch only where a trial trains, so `study status` and the dashboard start without it
        from policies.checkpoint import load_actor, trained_on
        from policies.finetune import fine_tune  # lazy: as above

        spec, t0 = self.spec, time.perf_counter()
        where = machine_columns(trained_on())
        row: dict[str, Any] = {"trial": trial.number, "worker": self.worker_id, "pruned": False, **where}
        trial.set_user_attr("worker", self.worker_id)
        trial.set_user_attr("machine", where)  # the dashboard's reviewer sees it beside the worker
        folder = self._mkdir(trial_dir(self.run_dir, trial.number))
        timings = {"build_s": 0.0, "finetune_s": 0.0, "eval_s": 0.0}
        values = {p.path: p.suggest(trial) for p in spec.space if not p.fixed}
        trial.set_user_attr("baseline", bool(trial.user_attrs.get("baseline", False)))
        # the values tried go in every row, a refused design's included
        row.update(spec.fixed)
        row.update(values)
        try:
            trials = trial.study.get_trials(deepcopy=False)
            lost = retry_of(trials[trial.number])
            first = min((t.number for t in trials if lost is not None and retry_of(t) == lost), default=trial.number)
            if first != trial.number:  # two workers noticed the same lost trial at once
                raise TrialFailed(f"a second retry of trial {lost}, which trial {first} retries: not run")
            self.on_stage(trial.number, "build")
            try:
                design = spec.design(values)
                conditions = spec.conditions(design)
                paths = export_design(conditions[0], folder / "design")
            except DesignError as exc:
                raise TrialFailed(f"design refused: {exc}") from None
            except Exception as exc:  # a model that MuJoCo will not compile
                raise TrialFailed(f"model failed to build: {type(exc).__name__}: {exc}") from None
            row.update({k: (str(v) if isinstance(v, str) else v) for k, v in design.to_dict().items()})
            row["design_hash"] = design.digest()
            timings["build_s"] = time.perf_counter() - t0

            self.on_stage(trial.number, "fine-tune")
            t1 = time.perf_counter()
            task = spec.finetune_task()
            policy_dir = folder / "policy"
            # one worker pool for the fine-tune and the evaluation, each condition compiled once
            with Sampler(conditions[0], task.env_config(), n_workers=self.sampling_workers,
                         conditions=conditions) as sampler:
                if task.iterations > 0:
                    def judge(i: int, algo: Any) -> None:
                        """The pruner sees the policy's mean action on >= 20 fixed episodes, not a
                        noisy exploration batch (which pruned designs that score well)."""
                        if spec.pruner == "none" or (i + 1) % spec.report_every or len(spec.directions) > 1:
                            return
                        res = evaluate(algo.actor(deterministic=True), conditions[0], spec.scenario,
                                       spec.pruner_episodes, spec.pruner_seed, spec.horizon_s, sampler=sampler,
                                       conditions=conditions, randomize=spec.randomize)
                        trial.report(res.summary["success_rate"], i + 1)  # the step: iterations done
                        if trial.should_prune():
                            raise optuna.TrialPruned(f"pruned after {i + 1} fine-tune iterations")

                    fine_tune(spec.base_policy_dir, conditions[0], task, policy_dir, sampler=sampler,
                              after_iteration=judge)
                else:
                    shutil.copytree(spec.base_policy_dir, policy_dir, dirs_exist_ok=True)
                timings["finetune_s"] = time.perf_counter() - t1

                self.on_stage(trial.number, "evaluate")
                t2 = time.perf_counter()
                actor = load_actor(policy_dir)
                result = evaluate(actor, conditions[0], spec.scenario, spec.eval_episodes, spec.seed, spec.horizon_s,
                                  sampler=sampler, conditions=conditions, randomize=spec.randomize)
            timings["eval_s"] = time.perf_counter() - t2
            s = result.summary
            unstable = s["terminations"].get("unstable", 0) / s["episodes"]
            if unstable > UNSTABLE_LIMIT:
                raise TrialFailed(f"physics unstable in {unstable:.0%} of the episodes")
            lo, hi = s["success_ci95"]
            secondary = secondary_value(design, spec.secondary_objective) if spec.secondary_objective else None
            row.update(success_rate=s["success_rate"], ci_low=lo, ci_high=hi, secondary=secondary,
                       **_outcome_columns(s), state="COMPLETE", **timings, total_s=time.perf_counter() - t0)
            for key, value in (("success_ci95", [lo, hi]), ("outcome_fractions", s["outcome_fractions"]),
                               ("timings_s", {**timings, "total_s": row["total_s"]}),
                               ("unstable_fraction", unstable), ("design_hash", design.digest())):
                trial.set_user_attr(key, value)
            add_evidence(paths["build_sheet"], screening_evidence(s, spec.seed, task.iterations, task.batch_actions,
                                                                  trial.study.study_name) + task_lines(spec, design))
            files = [paths["scene"], paths["build_sheet"], paths["views"], paths["design"], policy_dir / "weights.npz",
                     policy_dir / "checkpoint.json", *self._pictures(trial, design, actor, s["success_rate"],
                                                                   folder)]
            for f in files:
                self.artifacts.upload(trial, f)
            save_note(trial, trial_note(s, spec.seed, timings))  # the last write to the trial, then the rows
            self.store.write_trial(row, episodes_table(result))
            return (s["success_rate"], secondary) if secondary is not None else s["success_rate"]
        except optuna.TrialPruned:
            row.update(state="PRUNED", pruned=True, **timings, total_s=time.perf_counter() - t0)
            self.store.write_trial(row)
            raise
        except TrialFailed as exc:  # the design's own fault: recorded, and the study goes on
            self._fail(trial, row, str(exc), timings, t0)
            raise
        except optuna.exceptions.UpdateFinishedTrialError:
            raise  # taken over by another worker (see __call__), not an error of this study
        except KeyboardInterrupt:
            trial.set_user_attr("interrupted", True)
            trial.set_user_attr("fail_reason", "interrupted (Ctrl-C); it runs once more on the next 'study run'")
            raise
        except Exception as exc:  # not the design's fault (a broken base policy, a full disk): stop the study
            reason = (f"stopped the study: {type(exc).__name__}: {exc}" if not isinstance(exc, UserError)
                      else f"stopped the study: {exc}")
            self._fail(trial, row, reason, timings, t0)
            raise StudyError("study run", f"trial {trial.number}: {reason}",
                             "trials that fail only for their design's sake; this error is not the design's, so "
                             "the study stopped (fix it, then 'study run' again)") from None

    def _fail(self, trial: optuna.Trial, row: dict[str, Any], reason: str, timings: dict[str, float],
              t0: float) -> None:
        trial.set_user_attr("fail_reason", reason)
        row.update(state="FAIL", fail_reason=reason, **timings, total_s=time.perf_counter() - t0)
        try:
            self.store.write_trial(row)
        except OSError:  # the disk is why it failed: the reason is in Optuna
            pass

    def _pictures(self, trial: optuna.Trial, design: Any, actor: Any, value: float, folder: Path) -> list[Path]:
        """A still of every design and, for a new best, a short video; never fails a trial."""
        # lazy: OpenGL (EGL/OSMesa) is loaded only when a trial draws its pictures
        from roach_design.evaluation.render import render_design_png, render_episode

        out: list[Path] = []
        shown = self.spec.conditions(design)[0]
        try:
            out.append(render_design_png(shown, folder / "design.png"))
            try:
                best = trial.study.best_value if len(self.spec.directions) == 1 else None
            except ValueError:  # no completed trial yet
                best = float("-inf")
            if best is not None and value > best:  # a new best (the first completed trial included)
                video = folder / "climb.mp4"
                render_episode(shown, actor, env_config_for(self.spec.scenario, self.spec.horizon_s),
                               self.spec.seed, video, 480, 272, max_frames=120)
                out.append(video)
        except Exception as exc:  # no OpenGL on this machine: the trial stands without pictures
            trial.set_user_attr("render_error", f"{type(exc).__name__}: {exc}")
        return out
