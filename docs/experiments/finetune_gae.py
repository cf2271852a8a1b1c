"""Does a shorter credit horizon help the per-design fine-tune? The panel fine-tuned and scored
exactly as ``roach-design bench finetune --panel studies/panel.toml --spec SPEC --seed SEED
--finetune-seed FTSEED --json`` does, with one change: the fine-tune's GAE lambda (the base
policy's 0.97 otherwise). A trial's batch of 2,500 actions holds 18-36 paths of the study's
episodes (docs/experiments/finetune_critic_ev.py), so its advantages are mostly noise; a
smaller lambda leans on the critic (the base checkpoint's, refitted after each step) and cuts
that variance, at the critic's bias.

python docs/experiments/finetune_gae.py LAMBDA SEED FTSEED > OUT.json
roach-design bench compare docs/bench-finetune-panel-study-seedSEED-ftFTSEED.json OUT.json

The output is the bench's JSON with the lambda in its ``finetune`` task (as
finetune_mix_starts.py records its starts), so that it pairs with the committed run of the same
seeds (``bench compare`` checks the episodes, policy and panel, and prints the lambda) and is
never pooled by ``bench draws`` as a draw of the plain fine-tune.
"""

import sys

from spec_panel import run  # docs/experiments/spec_panel.py, beside this script

import policies.finetune as finetune

if __name__ == "__main__":
    lam, seed, ftseed = float(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3])
    if not 0 < lam <= 1:
        raise SystemExit(f"LAMBDA = {lam} is not allowed: a number above 0 and at most 1")
    base_config = finetune.TRPOConfig

    class _Config(base_config):  # the fine-tune's config, its lambda replaced (read in this process only)
        def __init__(self, **kw):
            super().__init__(**{**kw, "gae_lambda": lam})

    finetune.TRPOConfig = _Config  # fine_tune builds its TRPOConfig by name from this module
    run(seed, ftseed, "gae_lambda", f"{lam:g} (docs/experiments/finetune_gae.py)")
