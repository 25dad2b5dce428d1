"""How fast each controller learns: MLP and the GAT variants, several bodies and seeds, one budget.

    python bench/learning_compare.py [--jobs 2] [--out results/learning_compare]
    python bench/learning_compare.py --summary-only      # the table of what has run so far

Every (task, variant, body, seed) trains one robot from a fresh policy with the default PPO
settings for --updates updates (512 env steps each) and evaluates the deterministic policy (the
Gaussian mean, what fitness measures) at updates 0, --every, 2 --every, ... Bodies: the
two-legged walker of the learning test and --random-bodies random 5x5 bodies (the same for every
task and variant). Each run writes one JSON file under OUT/runs/ (and the trained robot's
weights beside it, git-ignored: the parents of experiments/transfer.py), and a run whose JSON
exists is not repeated, so an interrupted benchmark resumes; runs are ordered seed by seed, so a partial
benchmark holds whole seeds. The summary prints, per task and variant, the mean and std over
bodies x seeds of the deterministic return at each evaluation, and the ratio of the mean at the
last update to the MLP's, and writes OUT/summary.md and summary.json.

Variants are a method plus PolicyConfig keys; `gat-local/rows` and `gat-global/rows` are the
paper's controllers.
"""
from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from bench_ppo import BODY  # noqa: E402

VARIANTS = {
    "mlp": ("mlp", {}),
    "gat-local/rows": ("gat-local", {}),
    "gat-local/shared": ("gat-local", {"actor_head": "shared"}),
    "gat-local/shared+node-norm": ("gat-local", {"actor_head": "shared", "node_norm": "node"}),
    "gat-global/rows": ("gat-global", {}),
    "gat-global/shared": ("gat-global", {"actor_head": "shared"}),
}
TASKS = ("Walker-v0", "Carrier-v1")


def bodies(n_random: int, seed: int = 2026) -> dict[str, np.ndarray]:
    from codesign_ros.morphology import random_body
    rng = np.random.default_rng(seed)
    out = {"walker": BODY}
    for k in range(n_random):
        out[f"random{k}"] = random_body((5, 5), rng)
    return out


def run_path(out: Path, task: str, variant: str, body: str, seed: int) -> Path:
    return out / "runs" / task / variant.replace("/", "_") / f"{body}-seed{seed}.json"


def train_one(spec: dict) -> dict:
    """One robot: fresh policy, PPO, the curve of deterministic returns. Writes spec['path']."""
    import torch

    from codesign_ros import weights
    from codesign_ros.fsutil import atomic_write_json
    from codesign_ros.policies import PolicyConfig, make_actor_critic
    from codesign_ros.ppo import PPOConfig, derive_seed, evaluation_seed, train_ppo
    torch.set_num_threads(1)
    method, overrides = VARIANTS[spec["variant"]]
    body = np.array(spec["body_array"])
    model = make_actor_critic(method, body, spec["task"], PolicyConfig(**overrides),
                              seed=derive_seed(spec["seed"], 7))
    cfg = PPOConfig(num_updates=spec["updates"], eval_interval=spec["every"])
    res = train_ppo(model, spec["task"], cfg, seed=spec["seed"])
    # the trained robot (its best evaluation's weights), a parent for experiments/transfer.py
    weights.save(model, Path(spec["path"]).with_suffix(".safetensors"), {
        "fitness": repr(res.fitness), "eval_update": res.best_update,
        "eval_seed": evaluation_seed(spec["seed"]), "action_mode": cfg.action_mode,
        "torch_threads": cfg.torch_threads})
    result = {k: spec[k] for k in ("task", "variant", "body", "seed", "updates", "every")}
    result.update(method=method, policy=overrides, body_rows=body.tolist(),
                  curve=[[e["update"], e["eval_return"]] for e in res.curve],
                  train_return=[[e["update"], e["train_return"]] for e in res.curve],
                  wall_s=round(res.wall_time, 1), sim_steps=res.sim_steps)
    atomic_write_json(spec["path"], result)
    return result


def summarize(out: Path, variants, tasks) -> dict:
    runs = [json.loads(p.read_text()) for p in sorted((out / "runs").glob("*/*/*.json"))]
    table: dict = {}
    for r in runs:
        table.setdefault(r["task"], {}).setdefault(r["variant"], []).append(r)
    summary = {"tasks": {}}
    lines = ["| task | variant | runs | " + " | ".join(
        f"update {u}" for u in _updates(runs)) + " | last / MLP |", ""]
    lines[1] = "|" + "---|" * (len(_updates(runs)) + 4)
    for task in tasks:
        per = table.get(task, {})
        mlp_last = _last_mean(per.get("mlp", []))
        summary["tasks"][task] = {}
        for variant in variants:
            rs = per.get(variant, [])
            if not rs:
                continue
            stats = {}
            for u in _updates(runs):
                vals = [dict(map(tuple, r["curve"])).get(u) for r in rs]
                vals = [v for v in vals if v is not None]
                if vals:
                    stats[u] = (float(np.mean(vals)), float(np.std(vals)), len(vals))
            last = _last_mean(rs)
            ratio = last / mlp_last if mlp_last not in (None, 0.0) and last is not None else None
            summary["tasks"][task][variant] = {
                "runs": len(rs), "bodies": sorted({r["body"] for r in rs}),
                "seeds": sorted({r["seed"] for r in rs}),
                "return": {str(u): {"mean": m, "std": s, "n": n} for u, (m, s, n) in stats.items()},
                "last_over_mlp": ratio,
                "wall_s_mean": float(np.mean([r["wall_s"] for r in rs]))}
            cells = [f"{stats[u][0]:.2f} ± {stats[u][1]:.2f}" if u in stats else "—"
                     for u in _updates(runs)]
            lines.append(f"| {task} | {variant} | {len(rs)} | " + " | ".join(cells)
                         + f" | {'—' if ratio is None else f'{ratio:.2f}'} |")
    md = "\n".join(lines) + "\n"
    return summary, md


def _updates(runs) -> list[int]:
    return sorted({u for r in runs for u, _ in r["curve"]})


def _last_mean(rs) -> float | None:
    if not rs:
        return None
    return float(np.mean([r["curve"][-1][1] for r in rs]))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", default=",".join(TASKS))
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--random-bodies", type=int, default=2)
    ap.add_argument("--updates", type=int, default=60)
    ap.add_argument("--every", type=int, default=20)
    ap.add_argument("--jobs", type=int, default=2, help="runs in parallel (one core each)")
    ap.add_argument("--out", default="results/learning_compare")
    ap.add_argument("--summary-only", action="store_true")
    args = ap.parse_args(argv)
    tasks, variants = args.tasks.split(","), args.variants.split(",")
    unknown = sorted(set(variants) - set(VARIANTS))
    if unknown:
        ap.error(f"unknown variants {unknown}; known: {', '.join(VARIANTS)}")
    out = Path(args.out)
    if not args.summary_only:
        specs = []
        for seed in [int(s) for s in args.seeds.split(",")]:
            for bname, body in bodies(args.random_bodies).items():
                for task in tasks:
                    for variant in variants:
                        path = run_path(out, task, variant, bname, seed)
                        if not path.exists():
                            specs.append({"task": task, "variant": variant, "body": bname,
                                          "body_array": body.tolist(), "seed": seed,
                                          "updates": args.updates, "every": args.every,
                                          "path": str(path)})
        print(f"{len(specs)} runs to do, {args.jobs} at a time", flush=True)
        start = time.perf_counter()
        with mp.get_context("spawn").Pool(args.jobs, maxtasksperchild=1) as pool:
            for k, r in enumerate(pool.imap(train_one, specs)):
                print(f"[{k + 1}/{len(specs)} {time.perf_counter() - start:.0f}s] {r['task']} "
                      f"{r['variant']} {r['body']} seed {r['seed']}: "
                      + " ".join(f"{u}:{v:.2f}" for u, v in r["curve"])
                      + f" ({r['wall_s']:.0f}s)", flush=True)
    summary, md = summarize(out, variants, tasks)
    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    (out / "summary.md").write_text(md)
    print(md)
    return summary


if __name__ == "__main__":
    main()
