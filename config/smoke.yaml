# Seconds per run: the whole pipeline (GA, inheritance, PPO, checkpoints) on tiny budgets.
# For tests only; nothing learns at this size.
body_shape: [4, 4]
population_size: 3
robots: 5
ppo:
  num_steps: 16
  num_envs: 2
  num_minibatches: 2
  update_epochs: 2
  num_updates: 2
  eval_interval: 2   # evaluations at updates 0 and 2
  episode_steps: 50  # not Thrower-v0's 300: full-length evaluations were most of a smoke run
