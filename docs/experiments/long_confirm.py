"""Would a longer fine-tune change the design study's verdict? Its confirmation, re-run with
``[confirm]``'s fine-tune budget raised, on the baseline and chosen confirmed trials: every
design gets the same budget, the same fine-tune seeds and the same fresh episodes, exactly as
``study confirm`` runs them (``search.confirm.confirm_design``).

python docs/experiments/long_confirm.py SPEC TRIALS ITERATIONS BATCH [seeds=N] [episodes=N] [out=DIR] [against=DIR]

TRIALS: a comma list of trials in docs/experiments/long_confirm_params_450888d.json (the
confirmed designs of the design study's run at commit 450888d, read from that report's slice
plot; 0 is the baseline, always run first). seeds and episodes default to the spec's
[confirm] (2 and 200). Prints a JSON line a design as it finishes, each later one paired
against the baseline on the same episodes, and keeps its episodes in
``out/trial-N/confirmation.json``; ``against=DIR`` also pairs each design with its own
result in another run's folder (the same design at another budget). A finished fine-tune
in ``out`` is kept (the confirmation's own resume), so a re-run only re-evaluates.
"""

import json
import sys
import time
from dataclasses import replace
from pathlib import Path

from roach_design.evaluation.stats import paired_difference
from search.confirm import confirm_design
from search.spec import load_spec

PARAMS = Path(__file__).parent / "long_confirm_params_450888d.json"

if __name__ == "__main__":
    spec_path, trials = sys.argv[1], [t for t in sys.argv[2].split(",") if t != "0"]
    iterations, batch = int(sys.argv[3]), int(sys.argv[4])
    options = dict(a.partition("=")[::2] for a in sys.argv[5:])
    if unknown := set(options) - {"seeds", "episodes", "out", "against"}:
        raise SystemExit(f"unknown options {sorted(unknown)}; allowed: seeds=N, episodes=N, out=DIR, against=DIR")
    spec = load_spec(spec_path)
    spec = replace(spec, confirm_finetune_iterations=iterations, confirm_finetune_batch_actions=batch,
                   confirm_finetune_seeds=int(options.get("seeds", spec.confirm_finetune_seeds)),
                   confirm_episodes=int(options.get("episodes", spec.confirm_episodes)))
    params = json.loads(PARAMS.read_text())
    if missing := [t for t in trials if t not in params]:
        raise SystemExit(f"trials {missing} are not in {PARAMS}; allowed: {', '.join(params)}")
    out = Path(options.get("out", "runs/exp/long-confirm"))
    base = None
    for trial in ["0", *trials]:
        t0 = time.perf_counter()
        res = confirm_design(spec, params[trial], out / f"trial-{trial}")
        row = {"trial": int(trial), "iterations": iterations, "batch_actions": batch,
               "finetune_seeds": spec.confirm_finetune_seeds, "episodes": res["episodes"],
               "success": res["success_rate"], "ci95": [round(x, 3) for x in res["ci95"]],
               "seconds": round(time.perf_counter() - t0)}
        (out / f"trial-{trial}" / "confirmation.json").write_text(json.dumps({**row, "successes": res["successes"]}))
        base = base or res
        pairs = {"minus_baseline": base} if res is not base else {}
        if "against" in options:
            other = json.loads((Path(options["against"]) / f"trial-{trial}" / "confirmation.json").read_text())
            pairs["minus_against"] = other
        for key, b in pairs.items():
            p = paired_difference(res["successes"], b["successes"])
            row |= {key: p["difference"], f"{key}_ci95": [round(x, 3) for x in p["ci95"]],
                    f"{key}_mcnemar_p": p["mcnemar_p"]}
        print(json.dumps(row), flush=True)
