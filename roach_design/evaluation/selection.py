"""Model selection after the curriculum: every stage's final policy on the final task.

It lives above ``policies`` because choosing a policy means evaluating it.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from policies import checkpoint
from policies.curriculum import Stage, load_curriculum
from policies.networks import PolicySnapshot
from roach_design.core.design import Design
from roach_design.core.errors import CheckpointError
from roach_design.core.limits import SAMPLING_WORKERS
from roach_design.evaluation.evaluate import evaluate
from roach_design.sim.sampling import Sampler

VALIDATION_SEED = 777  # not the evaluation seeds (0 by default): the choice is made on held-out episodes
VALIDATION_EPISODES = 40


def select_stage(out_dir: str | Path, stages: list[Stage] | None = None, base_design: Design | None = None,
                 episodes: int = VALIDATION_EPISODES, seed: int = VALIDATION_SEED,
                 workers: int = SAMPLING_WORKERS) -> dict[str, Any]:
    """Score each stage on the last stage's task (full start, 30 s); keep the best, the later
    stage of the curriculum on a tie (40 episodes score in steps of 2.5 points).

    The checkpoint in ``out_dir`` becomes the selected stage's policy with that stage's
    own metadata (plus the scores and ``curriculum_complete``, so a later ``train base``
    does not resume from it); ``stages/validation.json`` records every stage's score.
    """
    out = Path(out_dir)
    actors = stage_actors(out)  # every stage's checkpoint read before any episode runs
    stages = stages or load_curriculum()
    # in curriculum order ("03-climb-edge" is stage 3), folders of no stage of it first: a tie goes
    # to the later stage, and never to a folder an earlier curriculum left
    order = {f"{i:02d}-{s.name}": i for i, s in enumerate(stages)}
    names = sorted(actors, key=lambda n: (order.get(n, -1), n))
    final = stages[-1]
    design = final.design(base_design or Design())
    scores = {}
    with Sampler(design, final.env_config(), n_workers=workers) as sampler:
        for name in names:
            res = evaluate(actors[name], design, "full", episodes, seed, 30.0, sampler=sampler)
            scores[name] = {"success_rate": res.summary["success_rate"], "ci95": res.summary["success_ci95"]}
    best = max(names, key=lambda n: (scores[n]["success_rate"], names.index(n)))
    last = checkpoint.read_meta(out)
    algo, meta = checkpoint.load(out / "stages" / best)
    checkpoint.save(algo, out, {**meta, "selected_stage": best, "validation": scores, "curriculum_complete": True,
                                "curriculum_wall_s": last.get("curriculum_wall_s", last.get("wall_s")),
                                "curriculum_iterations": last.get("curriculum_iterations", last["iteration"])})
    (out / "stages" / "validation.json").write_text(json.dumps({"selected": best, "scores": scores}, indent=2) + "\n")
    return {"selected": best, "scores": scores}


def stage_actors(out_dir: str | Path, option: str = "--out") -> dict[str, PolicySnapshot]:
    """Each finished stage's deterministic policy by name; a folder without stages/ (a copy of
    a checkpoint, a fine-tune) or a broken stage checkpoint is refused as ``option``."""
    out = Path(out_dir)
    found = sorted(p for p in (out / "stages").glob("*") if (p / checkpoint.META).is_file())
    if not found:
        raise CheckpointError(option, str(out), "a train base folder, whose stages/ holds each finished stage's "
                                                "checkpoint (this is a checkpoint without them, e.g. a copy or a "
                                                "fine-tune)")
    return {p.name: checkpoint.load_actor(p, option=option) for p in found}
