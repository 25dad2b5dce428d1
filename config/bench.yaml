# The reduced protocol of the README's co-design results (experiments/codesign.py): about
# 7 minutes per run with the manager and two trainer workers on a 2-core machine.
#   population 8, 20 robots trained per run: generations of 8, 4, 4, 4 newborns
#   16 PPO updates per robot = 8192 env steps (the paper: 1000 updates, ~512k steps)
#   a deterministic evaluation every 4 updates and before the first (fitness = the best)
# On Thrower-v0 PPO lifts a walker's evaluation return from ~0.02 to ~0.26 in its first
# 10 updates (results/learning/), so this budget is where it has learned, but only begun.
# Survival falls from 0.6 to 0.25 (the paper: 0.6 to 0.1) so that every generation has an
# even number of newborns for the two workers.
body_shape: [5, 5]
population_size: 8
robots: 20
survival_start: 0.6
survival_end: 0.25
min_survivors: 2
ppo:
  num_updates: 16
  eval_interval: 4
