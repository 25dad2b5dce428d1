# Minutes on one core: a real co-design (random bodies, mutation, inheritance, PPO), small
# enough for `make run`. 12 robots of 20 PPO updates (10k steps) each; at this budget PPO
# has barely started on Thrower-v0, so expect modest fitness.
body_shape: [5, 5]
population_size: 6
robots: 12
ppo:
  num_updates: 20
  eval_interval: 10
