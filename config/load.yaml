# Manager load benchmark (bench/bench_manager_load.py): 5x5 GAT-Local robots, so jobs, their
# inherited weights and the result blobs have a real run's sizes; the simulated workers train
# nothing, so the PPO section only keeps the job messages small. Population and budget come
# from the benchmark's arguments. Not a science configuration.
task: Thrower-v0
method: gat-local
seed: 0
body_shape: [5, 5]
population_size: 100
robots: 100000
ppo:
  num_steps: 16
  num_envs: 2
  num_minibatches: 2
  update_epochs: 2
  num_updates: 2
  eval_interval: 2
  episode_steps: 50
