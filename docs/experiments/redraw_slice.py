"""Redraw a committed study report's slice.png from its slice.html, in today's layout.

python docs/experiments/redraw_slice.py REPORT_DIR COMMIT (e.g. a report drawn at 450888d, before
the report's slice.png had three parameters a row)
reads every trial's parameters and screening value from the report's interactive slice plot
(Optuna's plotly figure: one panel a parameter, the marker colour the trial's number), puts
them back into an in-memory Optuna study with the distributions of the study's spec at that
commit (`git show COMMIT:studies/magnets-and-tether.toml`), and draws slice.png with the
report's own function (`search.report._slice_png`: at most three parameters a row). Used for
the design study, whose storage is not in the repository and whose re-run gives other trials.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import optuna

from search.report import _slice_png
from search.spec import parse_spec


def figure(html: str) -> tuple[list[dict], dict]:
    start = html.index("[", html.index("Plotly.newPlot("))
    decoder = json.JSONDecoder()
    data, end = decoder.raw_decode(html, start)
    layout, _ = decoder.raw_decode(html[end:].lstrip().lstrip(",").lstrip())
    return data, layout


def main(report_dir: Path, commit: str) -> None:
    spec = parse_spec(subprocess.run(["git", "show", f"{commit}:studies/magnets-and-tether.toml"],
                                     capture_output=True, text=True, check=True).stdout)
    space = {p.path: p for p in spec.space if not p.fixed}
    data, layout = figure((report_dir / "slice.html").read_text())
    params: dict[int, dict] = {}
    values: dict[int, float] = {}
    for k, trace in enumerate(data):
        name = layout["xaxis" if k == 0 else f"xaxis{k + 1}"]["title"]["text"]
        for number, x, y in zip(trace["marker"]["color"], trace["x"], trace["y"], strict=True):
            params.setdefault(number, {})[name] = x
            values[number] = y
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(direction="maximize")
    for number in sorted(params):
        dists = {}
        for name, x in params[number].items():
            p = space[name]
            if p.choices:  # plotly holds a categorical axis's values as text (strings as their repr)
                params[number][name] = next(c for c in p.choices if str(x) in (str(c), repr(c)))
                dists[name] = optuna.distributions.CategoricalDistribution(list(p.choices))
            else:
                dists[name] = optuna.distributions.FloatDistribution(p.low, p.high, log=p.log, step=p.step)
        study.add_trial(optuna.trial.create_trial(params=params[number], distributions=dists, value=values[number]))
    out = _slice_png(study, report_dir / "slice.png", target=None, target_name="success rate")
    print(f"{out}: {len(params)} trials, {len(space)} parameters")


if __name__ == "__main__":
    main(Path(sys.argv[1]), sys.argv[2])
