# The paper's scale (GA settings from Harada & Iba 2024, PPO as EvoGym's co-design runs).
# About 512k PPO steps per robot and 500-700 robots: for a cluster, not a laptop.
body_shape: [5, 5]
population_size: 25
robots: 500
robots_by_task:
  Pusher-v1: 700
survival_start: 0.6
survival_end: 0.1
min_survivors: 2
mutation_rate: 0.1
mutation_attempts: 50
ppo:
  learning_rate: 2.5e-4
  adam_eps: 1.0e-5
  gamma: 0.99
  gae_lambda: 0.95
  clip_coef: 0.1
  ent_coef: 0.01
  vf_coef: 0.5
  max_grad_norm: 0.5
  num_steps: 128
  num_envs: 4
  update_epochs: 4
  num_minibatches: 4
  num_updates: 1000
  eval_interval: 50
policy:
  hidden: [64, 64]
  gat_channels: 32
  gat_heads: 2
