# The study the compose `init` service creates: `acpstudy study create --config /config/study.yaml`.
# Flags on the command line win over this file. Keys: task, method, seeds, seed_base, budget,
# target, r_max, sampler, sampler_options, pruner, pruner_options, fix, range, grid, expert.
# `acpstudy params` lists every parameter name `fix` and `range` accept.
task: InvertedPendulum-v5
method: acp          # np, ap, pirl, acp, acp-no-ext, acp-no-res
seeds: 3             # seeds per trial (the paper's 3)
budget: 1000000      # fine-tuning steps at most per seed
sampler: tpe         # tpe, random, qmc, gp, cmaes or grid
pruner: none         # none, median, halving or hyperband
# fix:               # parameters held constant
#   n_exp: 1000
#   bc.epochs: 200
# range:             # new bounds of searched parameters
#   ppo.learning_rate: [1.0e-5, 1.0e-3]
