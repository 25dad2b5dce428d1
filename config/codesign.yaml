# The co-design protocol where robots learn (experiments/codesign.py, the README's co-design
# rerun): about 20 minutes per run with the manager and two trainer workers on a 2-core machine.
#   population 8, 28 robots trained per run: generations of 8, 4, 4, 4, 4, 4 newborns
#     (5 generations after the first; survival held at 0.5 so that every generation has an
#     even number of newborns for the two workers)
#   60 PPO updates per robot = 30,720 env steps (the paper: 1000 updates, ~512k steps)
#   a deterministic evaluation every 10 updates and before the first (fitness = the best)
# Why 60 updates: in bench/learning_compare.py a fresh MLP on the walker body has learned by
# update 40 in each of seeds 0-2 (Carrier-v1: from -1.1/-1.2 to 1.1-1.8 at 40, 1.6-2.2 at 60;
# Walker-v0: 2.1-3.6 at 40, 4.9-6.3 at 60). On its two random 5x5 bodies it mostly has not:
# finding bodies that learn within the budget is the co-design's job.
body_shape: [5, 5]
population_size: 8
robots: 28
survival_start: 0.5
survival_end: 0.5
min_survivors: 2
ppo:
  num_updates: 60
  eval_interval: 10
