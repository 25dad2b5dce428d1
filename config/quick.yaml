# Minutes on one core: a real co-design (random bodies, mutation, inheritance, PPO), small
# enough for `make run`. 10 robots of 12 PPO updates (6k steps) each; at this budget PPO
# has barely started on Thrower-v0, so expect modest fitness.
body_shape: [5, 5]
population_size: 6
robots: 10
ppo:
  num_updates: 12
  eval_interval: 6
