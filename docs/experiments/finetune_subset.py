"""Does the per-design fine-tune gain when TRPO moves fewer parameters? The panel fine-tuned and
scored exactly as ``roach-design bench finetune --panel studies/panel.toml --spec SPEC --seed
SEED --finetune-seed FTSEED --json`` does, with one change: the trust-region step moves only a
subset of the actor (the rest stays the base policy's).

A trial's two batches hold 40-70 lumpy outcomes (docs/experiments/finetune_critic_ev.py), and
the full actor has 7,246 parameters; the step of a fixed KL is spent along the gradient's
noise as much as along its signal. In a subspace of a few hundred (the mean's output layer) or
a few (its bias, a per-design trim of the 7 commands) the same outcomes estimate fewer
directions, at the cost of what those directions can express.

python docs/experiments/finetune_subset.py SUBSET SEED FTSEED [KL] > OUT.json     (SUBSET: last | bias)

KL, if given, replaces the spec's trust region: a step of the same KL moves a small subspace
further along each of its directions, and a bias-only step at the spec's 0.01 shifts the mean
command by at most sqrt(2 x 0.01) x 0.2 = 0.028 (exploration std 0.2).
roach-design bench compare docs/bench-finetune-panel-study-seedSEED-ftFTSEED.json OUT.json

The output is the bench's JSON with the subset in its ``finetune`` task as ``trainable``
(docs/experiments/spec_panel.py).
"""

import sys

from spec_panel import run  # docs/experiments/spec_panel.py, beside this script

import policies.finetune as finetune

SUBSETS = {  # what TRPO moves; the actor's log std (7) in both, as in the plain fine-tune
    "last": "the mean's output layer (64 x 7 weights, 7 biases) and the log std: 462 of the actor's parameters",
    "bias": "the mean's output bias and the log std: 14 of the actor's parameters",
}


def trainable(policy, subset: str) -> list:
    out = policy.mean_net[-1]
    return ([out.weight] if subset == "last" else []) + [out.bias, policy.log_std]


if __name__ == "__main__":
    subset, seed, ftseed = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
    kl = float(sys.argv[4]) if len(sys.argv) > 4 else None
    if subset not in SUBSETS:
        raise SystemExit(f"SUBSET = {subset!r} is not allowed: one of {', '.join(SUBSETS)}")
    load = finetune.checkpoint.load

    def _load(policy_dir):  # every checkpoint this process loads: the zero-shot side never calls update
        algo, meta = load(policy_dir)
        keep = trainable(algo.policy, subset)
        # TRPO.update, flat_params and set_flat_params all read policy.parameters(), so the
        # gradient, the Fisher products and the line search see the subset alone
        algo.policy.parameters = lambda recurse=True: iter(keep)
        return algo, meta

    finetune.checkpoint.load = _load
    run(seed, ftseed, "trainable", f"{SUBSETS[subset]} (docs/experiments/finetune_subset.py {subset})",
        **({"max_kl": kl} if kl is not None else {}))  # FineTuneTask refuses a KL out of its range
