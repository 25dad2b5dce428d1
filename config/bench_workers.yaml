# Throughput benchmark (bench/bench_workers.py): a small run whose robots all cost the same
# PPO budget, so robots per hour compare one worker with two. Not a science configuration.
task: Thrower-v0
method: mlp
seed: 0
population_size: 4
robots: 12
ppo:
  num_updates: 4
  eval_interval: 4
