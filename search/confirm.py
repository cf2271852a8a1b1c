"""Confirmation: screening picks candidates, fresh seeds decide.

A trial's value is a screen (tens of episodes, one fine-tune seed, the episodes the
sampler steered towards). The study's top ``confirm.top_k`` designs and the baseline are
each fine-tuned again with ``confirm.finetune_seeds`` fresh seeds (for the screening's
budget, or ``confirm.finetune_iterations`` x ``confirm.finetune_batch_actions``) and evaluated on
``confirm.episodes`` episodes whose seeds are disjoint from the screening's and the same
for every design, so the best can be compared with the baseline episode by episode.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path
from typing import Any

import optuna
import pyarrow as pa

from roach_design.core.errors import UserError
from roach_design.core.limits import SAMPLING_WORKERS
from roach_design.core.seeding import path_seed
from roach_design.evaluation.evaluate import evaluate, reached
from roach_design.evaluation.stats import holm_adjust, paired_difference, verdict, wilson_interval
from roach_design.sim.sampling import Sampler
from search.spec import StudySpec
from search.store import MACHINE_FIELDS, _atomic_write, machine_columns, machine_text

CONFIRM_ATTR = "confirmations"  # study user attribute: design hash -> confirmation
VERDICT_TEXT = {"better": "better than the baseline", "worse": "worse than the baseline",
                "not distinguishable": "not distinguishable from the baseline"}
# what a confirmation says of its best against the baseline, as the status and the export carry it
COMPARISON_KEYS = ("improvement", "improvement_ci95", "mcnemar_p", "holm_p", "compared", "verdict")
NOT_SHOWN_WHY = ("the paired interval includes 0, or McNemar's p, Holm-adjusted over the confirmed designs, "
                 "is 0.05 or more")
CONFIRM_SCHEMA = pa.schema([("trial", pa.int64()), ("design_hash", pa.string()), ("baseline", pa.bool_()),
                            ("finetune_seed", pa.int64()), ("episode", pa.int32()), ("seed", pa.uint64()),
                            ("success", pa.bool_()), ("outcome", pa.string())]
                           + MACHINE_FIELDS)


def eval_seed(spec: StudySpec, j: int) -> int:
    """Evaluation seed after fine-tune seed ``j``: the same for every design; its episode seeds
    ``path_seed(seed, i)`` are disjoint from the screening's ``path_seed(spec.seed, i)``."""
    return path_seed(spec.confirm_seed, j) % (2**31)


def confirm_settings(spec: StudySpec, params: dict[str, Any]) -> dict[str, Any]:
    """All a confirmation of ``params`` depends on besides its design: a record made under other
    settings (another seed, episode count, budget, task or base policy, after ``--replace-spec``
    or a retrained base) is not this spec's confirmation, and pairing it with one would mix them."""
    from policies.checkpoint import weights_digest  # lazy: torch only where the confirmation trains

    conditions = spec.conditions(spec.design(params))
    task = spec.confirm_finetune_task()
    settings = {"episodes": spec.confirm_episodes, "scenario": spec.scenario, "horizon_s": spec.horizon_s,
                "randomize": spec.randomize, "conditions": [c.digest() for c in conditions],
                "finetune": {k: v for k, v in task.__dict__.items() if k != "seed"},
                "finetune_seeds": [spec.confirm_finetune_seed(j) for j in range(spec.confirm_finetune_seeds)],
                "eval_seeds": [eval_seed(spec, j) for j in range(spec.confirm_finetune_seeds)],
                "base_weights_sha256": weights_digest(spec.base_policy_dir)}  # as a fine-tune's resume checks
    return json.loads(json.dumps(settings))  # as the study's JSON attributes give it back


def confirm_design(spec: StudySpec, params: dict[str, Any], folder: Path, sampling_workers: int = SAMPLING_WORKERS,
                   on_stage: Any = None) -> dict[str, Any]:
    """Fine-tune ``params``'s design with each confirmation seed and evaluate it on fresh seeds."""
    # lazy: torch only where the confirmation trains, so `study status` can read its summary without it
    from policies.checkpoint import load_actor, trained_on
    from policies.finetune import fine_tune, finished  # lazy: as above

    design = spec.design(params)
    conditions = spec.conditions(design)
    per = spec.confirm_episodes // spec.confirm_finetune_seeds
    rows, successes = [], []
    task0 = spec.confirm_finetune_task()
    with Sampler(conditions[0], task0.env_config(), n_workers=sampling_workers, conditions=conditions) as sampler:
        for j in range(spec.confirm_finetune_seeds):
            ft_seed = spec.confirm_finetune_seed(j)
            policy = folder / f"finetune-seed-{j}" / "policy"
            if on_stage:
                on_stage(f"fine-tune {j + 1}/{spec.confirm_finetune_seeds}")
            if task0.iterations > 0:
                task = replace(task0, seed=ft_seed)
                # an interrupted confirmation resumes at the fine-tune it was in
                if not finished(policy, spec.base_policy_dir, conditions[0], task):
                    step = (lambda i, _, j=j: on_stage(f"fine-tune {j + 1}/{spec.confirm_finetune_seeds}, "
                                                        f"iteration {i + 1}/{task0.iterations}")) if on_stage else None
                    fine_tune(spec.base_policy_dir, conditions[0], task, policy, sampler=sampler, report=step)
            else:
                policy = spec.base_policy_dir
            if on_stage:
                on_stage(f"evaluate {j + 1}/{spec.confirm_finetune_seeds}")
            result = evaluate(load_actor(policy), conditions[0], spec.scenario, per, eval_seed(spec, j), spec.horizon_s,
                              sampler=sampler, conditions=conditions, randomize=spec.randomize)
            for i, (p, ok) in enumerate(zip(result.paths, reached(result), strict=True)):  # the screening's goal
                successes.append(ok)
                rows.append({"finetune_seed": ft_seed, "episode": j * per + i, "seed": p.seed, "success": ok,
                             "outcome": p.info.get("outcome", "")})
    n, k = len(successes), sum(successes)
    return {"params": params, "design_hash": design.digest(), "successes": successes, "episodes": n,
            "success_rate": k / n, "ci95": list(wilson_interval(k, n)), "rows": rows,
            "finetune_iterations": task0.iterations, "finetune_batch_actions": task0.batch_actions,
            # absolute: export-best reads it from whatever folder it is run in
            "policy": str((folder / "finetune-seed-0" / "policy").resolve()) if task0.iterations > 0
            else str(spec.base_policy_dir.resolve()),
            "machine": trained_on(), "settings": confirm_settings(spec, params)}


def candidates(study: optuna.Study, spec: StudySpec) -> list[optuna.trial.FrozenTrial]:
    """The baseline trial and the top-k other completed designs by screening value (distinct designs)."""
    done = [t for t in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.COMPLETE,))]
    base = [t for t in done if t.user_attrs.get("baseline")]
    ranked = sorted((t for t in done if not t.user_attrs.get("baseline")), key=lambda t: (-t.values[0], t.number))
    seen = {t.user_attrs.get("design_hash") for t in base}
    top = []
    for t in ranked:
        h = t.user_attrs.get("design_hash")
        if h in seen:
            continue
        seen.add(h)
        top.append(t)
        if len(top) == spec.confirm_top_k:
            break
    return base[:1] + top


def run_confirmation(study: optuna.Study, spec: StudySpec, run_dir: Path, sampling_workers: int = SAMPLING_WORKERS,
                     on_stage: Any = None) -> dict[str, Any]:
    """Confirm what is not confirmed yet; store each design's result and the comparison."""
    chosen = candidates(study, spec)
    if not any(t.user_attrs.get("baseline") for t in chosen):
        raise ValueError("the baseline trial has not completed; run the study first")
    done, kept = {}, study.user_attrs.get(CONFIRM_ATTR, {})
    for h, c in kept.items():
        # records from before settings were kept have none, and stay; stale ones go, with their rows
        try:
            same = c.get("settings") is None or c["settings"] == confirm_settings(spec, c["params"])
        except UserError:  # its design no longer builds under today's rules: not this spec's confirmation
            same = False
        if same:
            done[h] = c
        else:
            (run_dir / "results" / "confirmations" / f"part-{h}.parquet").unlink(missing_ok=True)
    if len(done) < len(kept):
        study.set_user_attr(CONFIRM_ATTR, done)
    for t in chosen:
        h = t.user_attrs["design_hash"]
        if h in done:
            continue
        res = confirm_design(spec, dict(t.params), run_dir / "confirm" / h, sampling_workers,
                             (lambda s, n=t.number: on_stage(n, s)) if on_stage else None)
        where = machine_columns(res["machine"])
        rows = [{"trial": t.number, "design_hash": h, "baseline": bool(t.user_attrs.get("baseline")), **r, **where}
                for r in res.pop("rows")]
        _atomic_write(pa.Table.from_pylist(rows, schema=CONFIRM_SCHEMA),
                      run_dir / "results" / "confirmations" / f"part-{h}.parquet")
        done[h] = {"trial": t.number, "baseline": bool(t.user_attrs.get("baseline")),
                   "screening_success_rate": t.values[0], **res}
        study.set_user_attr(CONFIRM_ATTR, done)  # after every design: an interrupted confirmation resumes
    return summary(study)


def summary(study: optuna.Study) -> dict[str, Any] | None:
    """Best confirmed design, the baseline, and the paired improvement; None before confirmation.

    The best is picked from the confirmed designs on the very episodes it is then compared on,
    so its verdict uses McNemar's p adjusted by Holm over every confirmed design against the
    baseline (``holm_p``): with three candidates a raw p of 0.03 is not a result."""
    done = study.user_attrs.get(CONFIRM_ATTR, {})
    base = next((c for c in done.values() if c["baseline"]), None)
    if base is None or len(done) < 1:
        return None
    best = max(done.values(), key=lambda c: (c["success_rate"], c["baseline"], -c["trial"]))
    paired = paired_difference(best["successes"], base["successes"])
    strip = ("successes",)
    # every confirmed design against the baseline, paired: what each search pick really bought
    against = {c["trial"]: paired_difference(c["successes"], base["successes"]) for c in done.values()
               if not c["baseline"]}
    holm = dict(zip(against, holm_adjust([p["mcnemar_p"] for p in against.values()]), strict=True))
    best_p = holm.get(best["trial"], paired["mcnemar_p"])  # the baseline against itself: p = 1
    return {"best": {k: v for k, v in best.items() if k not in strip},
            "against_baseline": [{"trial": n, "difference": p["difference"], "ci95": p["ci95"],
                                  "mcnemar_p": p["mcnemar_p"], "holm_p": holm[n]}
                                 for n, p in sorted(against.items())],
            "baseline": {k: v for k, v in base.items() if k not in strip},
            "improvement": paired["difference"], "improvement_ci95": paired["ci95"],
            "mcnemar_p": paired["mcnemar_p"], "holm_p": best_p, "compared": len(against),
            "verdict": verdict(paired["ci95"], best_p),
            "confirmed": [{k: v for k, v in c.items() if k not in strip}
                          for c in sorted(done.values(), key=lambda c: c["trial"])]}


def p_text(mcnemar_p: float, holm_p: float, compared: int) -> str:
    """McNemar's p as every result line prints it, with Holm's where several designs were compared."""
    return f"McNemar p = {mcnemar_p:.2g}" + (f" (Holm-adjusted over {compared} designs: {holm_p:.2g})"
                                             if compared > 1 else "")


def budget_sentence(iterations: int | None, batch_actions: int | None) -> str:
    """The confirmation's fine-tune budget (studies confirmed before it was recorded say nothing)."""
    if iterations is None:
        return ""
    if iterations == 0:
        return " Every design was confirmed zero-shot (the base policy, not fine-tuned)."
    return (f" Every confirmed design, the baseline too, was fine-tuned {iterations} x {batch_actions:,} actions "
            "per fine-tune seed.")


def evidence_lines(s: dict[str, Any], records: dict[str, Any], study_name: str, finetune_seeds: int,
                   role: str = "best") -> list[str]:
    """What the confirmation showed, for the build sheet of an exported design (``role``: "best"
    or "baseline"): its rate and the baseline's on the same fresh episodes, the paired difference
    and its verdict, which of the fine-tuned policies ships beside it, and the command that
    prints the numbers again. A builder reads the sheet, not the study, so it says whether the
    design was shown better than the baseline or only scored higher inside the noise. ``s``: the
    study's ``summary``; ``records``: its confirmations by design hash (with their episodes)."""
    b, base = s["best"], s["baseline"]
    this = base if role == "baseline" else b

    def pct(x: float) -> str:
        return f"{100 * x:.1f}%"

    def row(label: str, c: dict[str, Any]) -> str:
        return (f"| {label}, trial #{c['trial']} | {pct(c['success_rate'])} [{pct(c['ci95'][0])}, "
                f"{pct(c['ci95'][1])}] | {c['episodes']} |")

    lines = [f"## Evidence (study `{study_name}`, confirmed on fresh seeds)", "",
             "| design | success [95% Wilson] | fresh episodes |", "| --- | --- | --- |"]
    if b["baseline"]:
        lines += [row("this design, the baseline", base), "",
                  "No searched design scored above the baseline on the fresh episodes: this is the baseline design."]
    else:
        lo, hi = s["improvement_ci95"]
        lines += [row("the best confirmed design" + (", this one" if role == "best" else ""), b),
                  row("the baseline" + (", this one" if role == "baseline" else ""), base), "",
                  f"Best minus baseline, paired on the same episodes: {100 * s['improvement']:+.1f} points "
                  f"[{100 * lo:+.1f}, {100 * hi:+.1f}], {p_text(s['mcnemar_p'], s['holm_p'], s['compared'])}: "
                  f"**{VERDICT_TEXT[s['verdict']]}**"
                  + (f" ({NOT_SHOWN_WHY})." if s["verdict"] == "not distinguishable" else ".")]
        if s["verdict"] != "better":
            lines.append("These episodes do not show the best design better than the baseline, so the "
                         "baseline is exported beside it (`baseline/`)." if role == "best" else
                         "The best confirmed design (the folder above this one) is not shown better than "
                         "this design on these episodes.")
    lines.append("")
    budget = budget_sentence(this.get("finetune_iterations"), this.get("finetune_batch_actions")).strip()
    if this.get("finetune_iterations"):
        record = records[this["design_hash"]]
        per = this["episodes"] // finetune_seeds
        lines.append(f"{budget} The policy beside this sheet (`policy/`) is the fine-tune with the first of the "
                     f"{finetune_seeds} fine-tune seeds; it climbed {sum(record['successes'][:per])} of its {per} "
                     "episodes, the first of the confirmed ones.")
    elif budget:
        lines.append(budget)
    if "machine" in this:  # the same seeds give the same episodes on this machine class, not on every one
        lines.append(f"Measured on {machine_text(machine_columns(this['machine']))}; on another CPU the rates "
                     "agree within their intervals, not to the episode.")
    lines.append(f"`roach-design study status {study_name}` prints these numbers from the study's storage.")
    return lines
