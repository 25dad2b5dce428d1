"""PPO training wall time / bare simulator time, for the MLP and GAT controllers.

One robot on Thrower-v0 at the default PPO settings (4 envs x 128 steps, 4 epochs, 4
minibatches, a deterministic evaluation every 50 updates), trained for --updates updates. The
denominator is the same number of bare ``sim.step()`` calls (with random actions, episodes reset
at the task's length) on the same body, timed before and after the training runs in this one
process; the ratio is what a user pays beyond the physics.

    python bench/bench_ppo.py [--updates 50] [--task Thrower-v0]
"""
from __future__ import annotations

import argparse
import json
import platform
import time

import numpy as np
import torch

from codesign_ros.envs import RobotEnv
from codesign_ros.policies import make_actor_critic
from codesign_ros.ppo import PPOConfig, train_ppo

BODY = np.array([[3, 3, 3, 3, 3],
                 [3, 3, 3, 3, 3],
                 [3, 3, 0, 3, 3],
                 [3, 3, 0, 3, 3],
                 [3, 3, 0, 3, 3]])


def bare_sim_seconds(task: str, body: np.ndarray, steps: int, seed: int = 0) -> float:
    """Seconds for ``steps`` bare sim.step() calls, the PPO loop's episodes replayed."""
    env = RobotEnv(task, body)
    sim = env._sim_env.sim
    rng = np.random.default_rng(seed)
    actions = rng.uniform(0.6, 1.6, size=(env.max_steps, env.num_actuators))
    done = 0
    elapsed = 0.0
    while done < steps:
        env.reset(seed)
        sim = env._sim_env.sim
        n = min(env.max_steps, steps - done)
        t0 = time.perf_counter()
        for t in range(n):
            sim.set_action("robot", actions[t])
            sim.step()
        elapsed += time.perf_counter() - t0
        done += n
    env.close()
    return elapsed


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--updates", type=int, default=50)
    ap.add_argument("--task", default="Thrower-v0")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    cfg = PPOConfig(num_updates=args.updates)
    runs = {}
    for method in ("mlp", "gat-local"):
        model = make_actor_critic(method, BODY, args.task, seed=0)
        res = train_ppo(model, args.task, cfg, seed=0)
        runs[method] = res
    steps = runs["mlp"].sim_steps
    assert all(r.sim_steps == steps for r in runs.values())
    # bare physics, measured twice around the training runs' order effects
    bare = [bare_sim_seconds(args.task, BODY, steps) for _ in range(2)]
    bare_s = float(np.mean(bare))
    out = {
        "machine": f"{platform.node()} {platform.processor() or platform.machine()}, "
                   f"torch {torch.__version__}, 1 thread",
        "task": args.task, "updates": args.updates, "sim_steps": steps,
        "bare_sim_s": round(bare_s, 2),
        "bare_sim_ms_per_step": round(1000 * bare_s / steps, 3),
    }
    for method, res in runs.items():
        out[f"{method}_wall_s"] = round(res.wall_time, 2)
        out[f"{method}_ratio"] = round(res.wall_time / bare_s, 3)
    return out


if __name__ == "__main__":
    r = main()
    print(json.dumps(r, indent=1))
    print(f"PPO wall / bare sim on {r['task']}:  MLP {r['mlp_ratio']:.3f} (target <= 1.15)   "
          f"GAT {r['gat-local_ratio']:.3f} (target <= 1.3)")
