"""The transfer experiment: whether an inherited policy gives a mutated child a head start.

    python bench/learning_compare.py          # trains the parents (60 PPO updates each)
    python experiments/transfer.py [--tasks Walker-v0,Carrier-v1] [--children 3] [--jobs 2]
    python experiments/transfer.py --summary-only       # the summary again from OUT/<task>.json

Parents are the robots bench/learning_compare.py trained: for every task and controller variant,
each body x seed it ran, with the weights of its best evaluation (what a co-design robot keeps
and passes on). Each parent body is mutated into --children children, the same children for
every variant. For every child and variant two policies play the same deterministic episode:

    inherited   the parent's weights mapped to the child: MapWeights for the GAT variants, the
                Harada & Iba transfer for the MLP (inheritance.map_weights)
    fresh       a fresh policy of the same controller for the child's body (what the child
                would start from without a parent; its seed also draws MapWeights' new rows)

and the paired jump-start is inherited - fresh. OUT/<task>.json keeps every child;
OUT/summary.md and summary.json give, per task and variant, the mean jump-start and a 95%
t-interval over parents (each parent's children averaged first: children of one parent share
its policy, so they are not independent samples), the share of children with a positive
jump-start, and the parents' mean fitness.
"""
from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import sys
import time
import zlib
from pathlib import Path

import numpy as np

from codesign_ros.stats import interval95, write_summary
from codesign_ros.variants import VARIANTS, canonical, check_variants, variant

ROOT = Path(__file__).resolve().parent.parent


def _seed(*parts) -> int:
    from codesign_ros.ppo import derive_seed
    return derive_seed(*[p if isinstance(p, int) else zlib.crc32(str(p).encode()) for p in parts])


def children_of(parent: dict, n: int) -> list[np.ndarray]:
    """Return the mutated children of a parent body: a function of its body and seed alone."""
    from codesign_ros.morphology import mutate
    body = np.array(parent["body_rows"])
    return [mutate(body, np.random.default_rng(_seed("child", parent["body"], parent["seed"], c)))
            for c in range(n)]


def jump_starts(unit: dict) -> dict:
    """Every child of one parent: inherited and fresh returns on the same episode."""
    import torch

    from codesign_ros import weights
    from codesign_ros.inheritance import map_weights
    from codesign_ros.morphology import body_hash
    from codesign_ros.policies import PolicyConfig, make_actor_critic
    from codesign_ros.ppo import evaluate_policy
    torch.set_num_threads(1)
    parent = weights.load(unit["weights"])
    meta = unit["parent"]
    method, keys, _ = variant(meta["variant"])
    body = np.array(meta["body_rows"])
    out = []
    for c, child_body in enumerate(children_of(meta, unit["children"])):
        init = _seed("init", meta["body"], meta["seed"], c)
        episode = _seed("episode", meta["body"], meta["seed"], c)
        inherited = map_weights(parent, body, child_body, meta["task"], seed=init)
        fresh = make_actor_critic(method, child_body, meta["task"], PolicyConfig(**keys),
                                  seed=init)
        r_inh, _ = evaluate_policy(inherited, episode)
        r_fresh, _ = evaluate_policy(fresh, episode)
        out.append({"child": c, "body": body_hash(child_body), "inherited": r_inh,
                    "fresh": r_fresh, "jump_start": r_inh - r_fresh})
    return {"task": meta["task"], "variant": canonical(meta["variant"]),
            "parent_body": meta["body"],
            "parent_seed": meta["seed"], "parent_fitness": max(v for _, v in meta["curve"]),
            "children": out}


def summarize(results: list[dict], tasks, variants) -> tuple[dict, str]:
    summary, lines = {}, [
        "| task | variant | parents | children | jump-start (mean over children) | 95% interval "
        "(over parents) | children > 0 | inherited | fresh | parent fitness |",
        "|---|---|---|---|---|---|---|---|---|---|"]
    for task in tasks:
        for name in variants:
            rs = [r for r in results if r["task"] == task and r["variant"] == name]
            if not rs:
                continue
            kids = [k for r in rs for k in r["children"]]
            per_parent = [np.mean([k["jump_start"] for k in r["children"]]) for r in rs]
            _, lo, hi = interval95(per_parent)
            mean = float(np.mean([k["jump_start"] for k in kids]))
            pos = float(np.mean([k["jump_start"] > 0 for k in kids]))
            row = {"parents": len(rs), "children": len(kids), "jump_start": mean,
                   "interval95": [lo, hi], "positive": pos,
                   "inherited": float(np.mean([k["inherited"] for k in kids])),
                   "fresh": float(np.mean([k["fresh"] for k in kids])),
                   "parent_fitness": float(np.mean([r["parent_fitness"] for r in rs]))}
            summary.setdefault(task, {})[name] = row
            lines.append(f"| {task} | {name} | {len(rs)} | {len(kids)} | {mean:+.3f} | "
                         f"[{lo:+.3f}, {hi:+.3f}] | {pos:.0%} | {row['inherited']:.3f} | "
                         f"{row['fresh']:.3f} | {row['parent_fitness']:.3f} |")
    return summary, "\n".join(lines) + "\n"


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", default="Walker-v0,Carrier-v1")
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--children", type=int, default=3, help="children per parent")
    ap.add_argument("--parents", default=str(ROOT / "results" / "learning_compare" / "runs"),
                    help="bench/learning_compare.py's runs folder")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--out", default=str(ROOT / "results" / "transfer"))
    ap.add_argument("--summary-only", action="store_true",
                    help="summarize OUT/<task>.json again (labels read under their current names)")
    args = ap.parse_args(argv)
    tasks, variants = args.tasks.split(","), check_variants(args.variants.split(","))
    out = Path(args.out)
    if args.summary_only:
        results = [dict(r, variant=canonical(r["variant"])) for task in tasks
                   if (out / f"{task}.json").exists()
                   for r in json.loads((out / f"{task}.json").read_text())["parents"]]
        if not results:
            sys.exit(f"no results under {out}: run experiments/transfer.py first")
        summary, md = summarize(results, tasks, variants)
        write_summary(out, summary, md)
        return summary
    units = []
    for path in sorted(Path(args.parents).glob("*/*/*.json")):
        meta = json.loads(path.read_text())
        blob = path.with_suffix(".safetensors")
        if meta["task"] in tasks and canonical(meta["variant"]) in variants and blob.exists():
            units.append({"parent": meta, "weights": str(blob), "children": args.children})
    if not units:
        sys.exit(f"no trained parents under {args.parents}: run bench/learning_compare.py")
    print(f"{len(units)} parents, {args.children} children each", flush=True)
    start, results = time.perf_counter(), []
    with mp.get_context("spawn").Pool(args.jobs) as pool:
        for r in pool.imap(jump_starts, units):
            results.append(r)
            js = " ".join(f"{k['jump_start']:+.3f}" for k in r["children"])
            print(f"[{len(results)}/{len(units)} {time.perf_counter() - start:.0f}s] {r['task']} "
                  f"{r['variant']} parent {r['parent_body']} seed {r['parent_seed']} "
                  f"(fitness {r['parent_fitness']:.2f}): {js}", flush=True)
    out.mkdir(parents=True, exist_ok=True)
    for task in tasks:
        rows = [r for r in results if r["task"] == task]
        (out / f"{task}.json").write_text(json.dumps(
            {"task": task, "children_per_parent": args.children, "parents": rows}, indent=1))
    summary, md = summarize(results, tasks, variants)
    write_summary(out, summary, md)
    return summary


if __name__ == "__main__":
    main()
