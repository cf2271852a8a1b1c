"""``study report``: Optuna's plots (PNG and interactive HTML), success against every
parameter with its interval, and the best design's pictures, on one Markdown page."""

from __future__ import annotations

import io
import shutil
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import optuna  # noqa: E402
import pandas as pd  # noqa: E402

from search import study as studies  # noqa: E402
from search.confirm import NOT_SHOWN_WHY, VERDICT_TEXT, budget_sentence, p_text  # noqa: E402
from search.objective import trial_dir  # noqa: E402
from search.spec import secondary_value, task_lines  # noqa: E402
from search.store import MACHINE_COLUMNS, ResultStore, machine_text  # noqa: E402


def _save_mpl(ax_or_fig: Any, path: Path) -> Path:
    fig = ax_or_fig.figure if hasattr(ax_or_fig, "figure") and not isinstance(ax_or_fig, plt.Figure) else ax_or_fig
    if not isinstance(fig, plt.Figure):  # optuna may return an array of axes
        fig = ax_or_fig.flat[0].figure
    fig.set_size_inches(8, 4.5)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def _png(plot: Callable[..., Any]) -> Callable[..., Path]:
    """An Optuna matplotlib plot as a writer of its PNG: ``(study, path, **kw) -> path``."""
    return lambda study, path, **kw: _save_mpl(plot(study, **kw), path)


def _slice_png(study: optuna.Study, path: Path, **kw: Any) -> Path:
    """Optuna's slice plot at most three parameters a row, the rows stacked in one picture: in
    its single row, ten searched fields squeeze into panels whose labels overlap, with the
    colour bar drawn over the last one."""
    import optuna.visualization.matplotlib as vm

    params = sorted({p for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE for p in t.params})
    rows = []
    for i, chunk in enumerate(np.array_split(np.array(params, dtype=object), -(-len(params) // 3) or 1)):
        axes = np.atleast_1d(vm.plot_slice(study, params=list(chunk), **kw))
        fig = axes.flat[0].figure
        fig.set_size_inches(3.4 * len(chunk) + 1.5, 3.6)
        if i:  # one title, over the first row
            fig.suptitle("")
            axes.flat[0].set_title("")
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=100, bbox_inches="tight")
        plt.close(fig)
        buf.seek(0)
        rows.append(plt.imread(buf))
    width = max(r.shape[1] for r in rows)
    plt.imsave(path, np.vstack([np.pad(r, ((0, 0), (0, width - r.shape[1]), (0, 0)), constant_values=1.0)
                                for r in rows]))
    return path


def importance_target(directions: list[str]) -> Callable[[optuna.trial.FrozenTrial], float] | None:
    """The target the importance plot ranks parameters by, or None for a single objective.

    With a target, optuna's default evaluator (PED-ANOVA) ranks the parameters that reach *low*
    target values, whatever the study's direction; the primary objective (success) is always
    maximized (``StudySpec.directions``), so a Pareto study hands it the negative, or the plot
    would rank what makes a design fail.
    """
    return None if len(directions) == 1 else (lambda t: -t.values[0])


def report(name: str, out_dir: str | Path, storage: str | None = None) -> dict[str, Path]:
    import optuna.visualization as vis
    import optuna.visualization.matplotlib as vm

    optuna.logging.set_verbosity(optuna.logging.ERROR)
    study, spec = studies.load(name, storage)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files: dict[str, Path] = {}
    complete = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    target = (lambda t: t.values[0]) if len(spec.directions) > 1 else None
    target_name = "success rate"
    plots = {}  # none before a completed trial: empty axes and matplotlib's warnings
    if complete:
        plots = {"history": (_png(vm.plot_optimization_history), vis.plot_optimization_history),
                 "slice": (_slice_png, vis.plot_slice)}
    if len(complete) >= 2:
        plots["importances"] = (_png(vm.plot_param_importances), vis.plot_param_importances)
    if complete and len(spec.directions) > 1:
        plots["pareto"] = (_png(vm.plot_pareto_front), vis.plot_pareto_front)
    notes = []
    for key, (png_fn, html_fn) in plots.items():
        kw = {} if key == "pareto" else {"target": target, "target_name": target_name}
        if key == "importances":
            kw["target"] = importance_target(spec.directions)
        with warnings.catch_warnings():
            # importance_target has already made the maximized success a low-is-better target
            warnings.filterwarnings("ignore", message="PedAnovaImportanceEvaluator computes")
            try:
                files[f"{key}_png"] = png_fn(study, out / f"{key}.png", **kw)
                html_fn(study, **kw).write_html(str(out / f"{key}.html"), include_plotlyjs="cdn")
                files[f"{key}_html"] = out / f"{key}.html"
            except (ValueError, RuntimeError) as exc:
                notes.append(f"- {key}: not drawn ({exc})")
    if len(spec.directions) == 1 and complete:  # the cost a builder pays, beside the success it buys
        files["cost_pareto_png"], front = _cost_front(study, spec, out / "cost_pareto.png")
        notes.append("- Pareto front of screening success against the magnets' mass (computed from the trials; "
                     "the study optimised success alone): " + ", ".join(
                         f"#{n} {v:.1%} at {m * 1000:.2f} g" for n, v, m in front))
    # read once, used twice
    trials = ResultStore(studies.study_folder(study, name) / "results").read_trials().to_pandas()
    if complete:
        files["success_vs_params_png"] = _success_vs_params(trials, spec, out / "success_vs_params.png")
    else:
        notes.append("- No plots: they are drawn from completed trials (`roach-design study run NAME`).")
    st = studies.status(name, storage)
    best_lines = _result_lines(name, st)
    shown = spec.design(st["best"]["params"]) if "best" in st else spec.design(spec.baseline_params())
    best_lines += task_lines(spec, shown, scene=False)
    if "best" in st:
        folder = trial_dir(studies.study_folder(study, name), st["best"]["trial"])
        for pic in ("design.png", "climb.mp4"):
            if (folder / pic).exists():
                shutil.copy(folder / pic, out / f"best_{pic}")
                files[f"best_{pic}"] = out / f"best_{pic}"
    md = [f"# Study {name}", "", f"{len(study.trials)} trials: " + ", ".join(
        f"{s.name.lower()} {sum(t.state == s for t in study.trials)}" for s in optuna.trial.TrialState
        if any(t.state == s for t in study.trials)), "", *best_lines, ""]
    for key in ("best_design.png", "history_png", "importances_png", "slice_png", "pareto_png",
                "cost_pareto_png", "success_vs_params_png"):
        if key in files:
            md.append(f"![{key}]({files[key].name})")
            html = files.get(key.replace("_png", "_html")) if key.endswith("_png") else None
            if html:
                md.append(f"[interactive]({html.name})")
            md.append("")
    if "best_climb.mp4" in files:
        md += ["[the best design climbing](best_climb.mp4)", ""]
    md += notes + machine_lines(trials)
    (out / "index.md").write_text("\n".join(md) + "\n")
    files["index"] = out / "index.md"
    return files


def machine_lines(trials: pd.DataFrame) -> list[str]:
    """Which machines the trials ran on, from their Parquet rows: a reader who re-runs the study
    on another machine class gets other trials from the first rounding that differs (README
    "Reproducing a number"), and can see here whether the machine differs."""
    if trials.empty:
        return []
    known = trials.dropna(subset=["machine_cpu"])
    lines = ["- Machines the trials ran on (the trials' Parquet rows, `machine_*` columns):"]
    for key, group in known.groupby(list(MACHINE_COLUMNS), dropna=False, sort=False):
        lines.append(f"  - {len(group)} trial{'s' * (len(group) != 1)} on "
                     + machine_text(dict(zip(MACHINE_COLUMNS, key, strict=True))))
    if len(known) < len(trials):
        n = len(trials) - len(known)
        lines.append(f"  - {n} trial{'s' * (n != 1)} without a machine record "
                     f"({'rows' if n != 1 else 'a row'} written before it)")
    return lines


def _result_lines(name: str, s: dict[str, Any]) -> list[str]:
    """The result first: the confirmed best against the baseline on the same fresh episodes
    (``s``: the study's ``status``)."""
    b = s.get("best")
    if not b:
        return ["No completed trial yet."]
    if "confirmed_success_rate" not in b:
        return [f"Not confirmed yet: the best screened design is trial #{b['trial']} at "
                f"{b['screening_success_rate']:.1%}; screening is not a result ('study confirm {name}').", ""]
    d, base = s["improvement_ci95"], s["baseline"]
    verdict = VERDICT_TEXT[s["verdict"]] + (f" ({NOT_SHOWN_WHY})" if s["verdict"] == "not distinguishable" else "")
    lines = ["## Result (confirmed on fresh seeds)", "",
             f"Best confirmed design: trial #{b['trial']}{' (the baseline itself)' if b['is_baseline'] else ''}, "
             f"success {b['confirmed_success_rate']:.1%} (95% Wilson {b['confirmed_ci95'][0]:.1%} to "
             f"{b['confirmed_ci95'][1]:.1%}) over {b['confirmed_episodes']} episodes; baseline (trial "
             f"#{base['trial']}) {base['confirmed_success_rate']:.1%} on the same episodes."
             + budget_sentence(b.get("confirmed_finetune_iterations"), b.get("confirmed_finetune_batch_actions")),
             "",
             ("**The baseline itself is the best confirmed design**: no searched design beat it on fresh seeds."
              if b["is_baseline"] else
              f"Best minus baseline: {s['improvement']:+.1%}, paired 95% interval {d[0]:+.1%} to {d[1]:+.1%}, "
              f"{p_text(s['mcnemar_p'], s['holm_p'], s['compared'])}: **{verdict}**."), "",
             "| trial | baseline | screening | confirmed | 95% interval | minus baseline, paired [95% CI], McNemar p |",
             "| --- | --- | --- | --- | --- | --- |"]
    vs = {a["trial"]: a for a in s["against_baseline"]}
    for c in s["confirmed"]:
        a = vs.get(c["trial"])
        diff = (f"{a['difference']:+.1%} [{a['ci95'][0]:+.1%}, {a['ci95'][1]:+.1%}], p = {a['mcnemar_p']:.2g}"
                + (f", Holm {a['holm_p']:.2g}" if s["compared"] > 1 else "")
                if a else "")
        lines.append(f"| {c['trial']} | {'yes' if c['baseline'] else ''} | {c['screening_success_rate']:.1%} | "
                     f"{c['success_rate']:.1%} | {c['ci95'][0]:.1%} to {c['ci95'][1]:.1%} | {diff} |")
    lines += ["", "Best design's parameters:", ""]
    lines += [f"- `{k}` = {v:.4g}" if isinstance(v, float) else f"- `{k}` = {v}" for k, v in b["params"].items()]
    if "pareto" in s:
        lines += ["", "Pareto front (screening values: success, cost):", ""]
        lines += [f"- trial #{p['trial']}: {p['values'][0]:.1%}, {p['values'][1]:.4g}" for p in s["pareto"]]
    return lines + [""]


def _cost_front(study: optuna.Study, spec: Any, path: Path) -> tuple[Path, list[tuple[int, float, float]]]:
    """Screening success against the four magnets' mass, the non-dominated trials marked."""
    pts = []
    for t in study.trials:
        if t.state == optuna.trial.TrialState.COMPLETE:
            mass = secondary_value(spec.design(dict(t.params)), "total_magnet_mass_kg")
            pts.append((t.number, t.values[0], mass))
    front = sorted((p for p in pts if not any(q[1] >= p[1] and q[2] <= p[2] and (q[1], q[2]) != (p[1], p[2])
                                              for q in pts)), key=lambda p: p[2])
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.scatter([p[2] * 1000 for p in pts], [p[1] for p in pts], s=14, alpha=0.6, label="trials")
    ax.plot([p[2] * 1000 for p in front], [p[1] for p in front], "o-", color="#e53935", label="Pareto front")
    ax.set_xlabel("mass of the four magnets and their switches (g)")
    ax.set_ylabel("screening success rate")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path, front


def _success_vs_params(trials: pd.DataFrame, spec: Any, path: Path) -> Path:
    done = trials[trials["state"] == "COMPLETE"]
    params = [p.path for p in spec.space if not p.fixed]
    cols = min(3, max(1, len(params)))
    rows = -(-len(params) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4 * cols, 3 * rows), squeeze=False)
    for ax, p in zip(axes.flat, params, strict=False):
        if len(done):
            y = done["success_rate"]
            x = done[p]
            if not pd.api.types.is_numeric_dtype(x):  # a categorical field (e.g. the grade): positions, labels
                cats = sorted(x.unique())
                ax.set_xticks(range(len(cats)), cats)
                x = x.map({c: i for i, c in enumerate(cats)})
            ax.errorbar(x.astype(float), y, yerr=[y - done["ci_low"], done["ci_high"] - y], fmt="o", ms=4,
                        capsize=2, alpha=0.8)
        ax.set_xlabel(p, fontsize=8)
        ax.set_ylabel("success rate", fontsize=8)
        ax.set_ylim(-0.05, 1.05)
    for ax in list(axes.flat)[len(params):]:
        ax.axis("off")
    fig.suptitle("success rate (95% Wilson interval) against each parameter", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
