"""The transfer experiment: does an inherited policy give a mutated child a head start?

For one task: a few parent bodies are trained well (GAT-Local and MLP, the same budget each);
each parent is mutated into several children, and every child is fine-tuned with the same small
budget from four starts:

    gat-mapweights  the parent's GAT policy through MapWeights (the paper's method)
    gat-scratch     a fresh GAT policy
    mlp-transfer    the parent's MLP policy through the Harada & Iba transfer
    mlp-scratch     a fresh MLP policy (EvoGym's baseline)

The deterministic evaluation return before fine-tuning is the jump-start; the curve after is
the learning speed. Everything is seeded; the JSON written holds every curve.

    python experiments/transfer.py --task Thrower-v0 --out results/transfer
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch

from codesign_ros.fsutil import atomic_write_json
from codesign_ros.inheritance import map_weights
from codesign_ros.morphology import body_hash, mutate, random_body
from codesign_ros.policies import make_actor_critic
from codesign_ros.ppo import PPOConfig, derive_seed, train_ppo

ARMS = {"gat-mapweights": ("gat-local", True), "gat-scratch": ("gat-local", False),
        "mlp-transfer": ("mlp-transfer", True), "mlp-scratch": ("mlp", False)}


def _train(model, task, updates, every, seed):
    res = train_ppo(model, task, PPOConfig(num_updates=updates, eval_interval=every), seed=seed)
    return {"initial_return": res.initial_return, "fitness": res.fitness,
            "curve": [(e["update"], e["eval_return"]) for e in res.curve],
            "wall_s": round(res.wall_time, 1), "sim_steps": res.sim_steps}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", required=True)
    ap.add_argument("--parents", type=int, default=2)
    ap.add_argument("--children", type=int, default=3, help="children per parent")
    ap.add_argument("--parent-updates", type=int, default=80)
    ap.add_argument("--parent-every", type=int, default=10)
    ap.add_argument("--child-updates", type=int, default=10)
    ap.add_argument("--child-every", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="results/transfer")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    out = Path(args.out) / f"{args.task}.json"
    result = {"task": args.task, "args": vars(args), "parents": []}
    start = time.perf_counter()
    for p in range(args.parents):
        rng = np.random.default_rng(derive_seed(args.seed, 1, p))
        body = random_body((5, 5), rng)
        parent = {"body": body_hash(body), "models": {}, "children": []}
        models = {}
        for method in ("gat-local", "mlp"):
            model = make_actor_critic(method, body, args.task, seed=derive_seed(args.seed, 2, p))
            parent["models"][method] = _train(model, args.task, args.parent_updates,
                                              args.parent_every, derive_seed(args.seed, 3, p))
            models[method] = model
            print(f"{args.task} parent {p} {method}: {parent['models'][method]['initial_return']:.3f}"
                  f" -> {parent['models'][method]['fitness']:.3f} "
                  f"({time.perf_counter() - start:.0f} s)", flush=True)
        for c in range(args.children):
            child_body = mutate(body, np.random.default_rng(derive_seed(args.seed, 4, p, c)))
            child = {"body": body_hash(child_body), "arms": {}}
            for arm, (method, inherit) in ARMS.items():
                init_seed = derive_seed(args.seed, 5, p, c)
                if inherit:  # MapWeights for the GAT, the Harada & Iba transfer for the MLP
                    src = models["gat-local" if method == "gat-local" else "mlp"]
                    model = map_weights(src, body, child_body, args.task, seed=init_seed)
                else:
                    model = make_actor_critic(method, child_body, args.task, seed=init_seed)
                child["arms"][arm] = _train(model, args.task, args.child_updates,
                                            args.child_every, derive_seed(args.seed, 6, p, c))
            parent["children"].append(child)
            line = "  ".join(f"{a} {v['initial_return']:.3f}->{v['fitness']:.3f}"
                             for a, v in child["arms"].items())
            print(f"{args.task} parent {p} child {c}: {line} ({time.perf_counter() - start:.0f} s)",
                  flush=True)
        result["parents"].append(parent)
        result["wall_s"] = round(time.perf_counter() - start, 1)
        atomic_write_json(out, result)  # partial results survive an interrupted run
    return result


if __name__ == "__main__":
    main()
