"""GAT fast path (batched dense attention, gat.py) vs PyG's GATConv: same outputs, time ratio.

Forward and forward+backward of one GATConv layer as the actor uses it, on a PPO minibatch
(128 graphs) and a rollout batch (4 graphs) of one 5x5 robot's observations.

    python bench/bench_gat.py
"""
from __future__ import annotations

import json
import time

import torch
from bench_ppo import BODY

from codesign_ros.envs import EDGE_SCALE
from codesign_ros.gat import dense_gat, reference_gat
from codesign_ros.policies import make_actor_critic


def _time(fn, repeats):
    fn()
    t0 = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - t0) / repeats


def main() -> dict:
    torch.set_num_threads(1)
    torch.manual_seed(0)
    model = make_actor_critic("gat-local", BODY, "Thrower-v0", seed=0)
    conv, graph = model.actor_gat, model.graph
    out = {}
    for batch in (4, 128, 512):
        obs = torch.randn(batch, graph.num_nodes, model.node_dim) * 0.1
        x, pos = model._inputs(obs)
        diff = (dense_gat(conv, graph, x, pos, EDGE_SCALE)
                - reference_gat(conv, graph, x, pos, EDGE_SCALE)).abs().max().item()
        reps = max(5, 2000 // batch)
        row = {"max_abs_diff": diff}
        for name, fn in (("dense", dense_gat), ("pyg", reference_gat)):
            with torch.no_grad():
                row[f"{name}_fwd_ms"] = 1000 * _time(
                    lambda: fn(conv, graph, x, pos, EDGE_SCALE), reps)
            xg = x.clone().requires_grad_()
            row[f"{name}_fwd_bwd_ms"] = 1000 * _time(
                lambda: fn(conv, graph, xg, pos, EDGE_SCALE).sum().backward(), reps)
        row["fwd_speedup"] = row["pyg_fwd_ms"] / row["dense_fwd_ms"]
        row["fwd_bwd_speedup"] = row["pyg_fwd_bwd_ms"] / row["dense_fwd_bwd_ms"]
        out[f"batch_{batch}"] = {k: round(v, 4) if k != "max_abs_diff" else v
                                 for k, v in row.items()}
    return out


if __name__ == "__main__":
    print(json.dumps(main(), indent=1))
