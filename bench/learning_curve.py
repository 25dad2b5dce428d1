"""Deterministic evaluation return of one robot during PPO training: how fast PPO learns here.

    python bench/learning_curve.py --task Walker-v0 --method mlp --updates 60 --every 10

Prints one line per evaluation (update, env steps, deterministic return, mean return of the last
10 stochastic training episodes) and the wall time. The default body
is the two-legged walker the learning test uses.
"""
from __future__ import annotations

import argparse
import json

import numpy as np
from bench_ppo import BODY

from codesign_ros.policies import make_actor_critic
from codesign_ros.ppo import PPOConfig, train_ppo


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="Walker-v0")
    ap.add_argument("--method", default="mlp")
    ap.add_argument("--updates", type=int, default=60)
    ap.add_argument("--every", type=int, default=10, help="updates between evaluations")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--body", help="JSON list of rows; default: the test's walker")
    args = ap.parse_args(argv)
    body = np.array(json.loads(args.body)) if args.body else BODY
    model = make_actor_critic(args.method, body, args.task, seed=0)
    cfg = PPOConfig(num_updates=args.updates, eval_interval=args.every)
    res = train_ppo(model, args.task, cfg, seed=args.seed, on_eval=lambda e: print(
        f"update {e['update']:4d}  steps {e['env_steps']:7d}  eval return "
        f"{e['eval_return']:8.3f}  training return (last 10 episodes) "
        f"{e['train_return'] if e['train_return'] is None else round(e['train_return'], 3)}",
        flush=True))
    print(f"{args.method} on {args.task}: fitness {res.fitness:.3f}, initial "
          f"{res.initial_return:.3f}, {res.wall_time:.0f} s, "
          f"{res.sim_steps / res.wall_time:.0f} sim steps/s")


if __name__ == "__main__":
    main()
