"""Lineages without selection: what a parent learned, after its child's mutation.

    python experiments/lineage.py [--tasks Walker-v0,Carrier-v1] [--generations 6]
        [--updates 20] [--every 10] [--seeds 0] [--random-bodies 2]
        [--methods mlp,mlp-transfer,gat-local/rows,...] [--jobs 2] [--out results/lineage]
    python experiments/lineage.py --summary-only

A chain: generation 0 trains a fresh policy for T (--updates) PPO updates on a start body; then,
G (--generations) times, the body is mutated by the GA's own operator (morphology.mutate, never a
body of the chain before), the child inherits its parent's trained weights (MapWeights for a GAT,
the Harada & Iba transfer for ``mlp-transfer``, nothing for ``mlp``) and trains T updates. The
bodies of a chain are a function of its start body and seed alone, the same for every method.

Every generation of an inheriting method also has its fresh control: a fresh policy of the same
controller trained T updates on the same body, with the same seeds. The MLP's control is ``mlp``'s
own chain (the same job); a GAT's is that GAT from scratch. A method is a controller of
bench/learning_compare.py's list (``gat-local/rows`` is the paper's GAT-Local) or
``mlp-transfer``.

Per generation, OUT/<task>/<start>-seed<k>/<method>.json records the body, the inherited policy's
return before training (the training's evaluation at update 0) beside the fresh control's on the
same body and episode (the paired jump-start), and the fitness after T updates (the best
evaluation) beside the control's. A chain's file is written after every generation and a chain
goes on from its last one, so a stopped experiment resumes. Trained weights, which the next child
inherits, are kept under OUT/jobs/ (git-ignored): where one is missing (another machine), the job
is trained again, and must give its recorded fitness.

The summary (OUT/summary.md, summary.json, fitness.png): per task and method, the fitness by
generation, mean and 95% t-interval over chains, the control's, and the paired difference
(chain - control) with its interval.
"""
from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import multiprocessing as mp
import time
from pathlib import Path

import numpy as np

from codesign_ros.stats import interval95, write_summary
from codesign_ros.variants import VARIANTS, canonical, variant
from codesign_ros.variants import WALKER_BODY as BODY

ROOT = Path(__file__).resolve().parent.parent

METHODS = ("mlp", "mlp-transfer", "gat-local/rows", "gat-global/rows")
TAG_BODY, TAG_TRAIN, TAG_INIT = 71, 72, 73   # derive_seed tags of a chain's draws


def controller(name: str) -> tuple[str, dict, dict, bool]:
    """Return (method, PolicyConfig keys, PPOConfig keys, inherits) of a chain's method."""
    if name == "mlp-transfer":
        return "mlp-transfer", {}, {}, True
    if canonical(name) not in VARIANTS:
        raise ValueError(f"unknown method {name!r}: mlp-transfer or one of {', '.join(VARIANTS)}")
    method, policy, ppo = variant(name)
    return method, policy, ppo, method != "mlp"


def control_of(name: str) -> str:
    """Return the chain whose generations are ``name``'s fresh controls (its own for a GAT)."""
    return "mlp" if name in ("mlp", "mlp-transfer") else name


def start_bodies(shape: tuple[int, int], n_random: int, seed: int = 2026) -> dict[str, list]:
    """Return the start bodies: the walker (for 5x5 grids) and ``n_random`` random bodies."""
    from codesign_ros.morphology import random_body
    rng = np.random.default_rng(seed)
    out = {"walker": BODY.tolist()} if tuple(shape) == BODY.shape else {}
    for k in range(n_random):
        out[f"random{k}"] = random_body(tuple(shape), rng).tolist()
    return out


def chain_bodies(start, seed: int, generations: int) -> list:
    """Return the chain's bodies, generation 0 to G: a function of the start body and seed."""
    from codesign_ros.morphology import Body, body_hash, mutate
    from codesign_ros.ppo import derive_seed
    bodies = [Body(np.array(start))]
    seen = {bodies[0].key}
    for g in range(1, generations + 1):
        child = mutate(bodies[-1], np.random.default_rng(derive_seed(seed, TAG_BODY, g)),
                       seen=seen)
        if child is None:
            raise RuntimeError(f"no new body for generation {g} of the chain from "
                               f"{body_hash(np.array(start))} (seed {seed})")
        bodies.append(Body(child))
        seen.add(bodies[-1].key)
    return bodies


def make_job(cfg, name: str, body, seed: int, g: int, init_weights: bytes | None):
    """Return generation ``g``'s job of chain method ``name`` (``init_weights``: inherited).

    Its seeds depend on (seed, g) alone, so the chains of every method and the controls train
    each generation's body with the same seeds and play the same evaluation episode.
    """
    from codesign_ros.evolution import Job
    from codesign_ros.ppo import derive_seed
    method, policy, ppo, _ = controller(name)
    if init_weights is None and method == "mlp-transfer":
        method = "mlp"  # a fresh MLP is the same job, whichever method it is for
    return Job(job_id=f"{name}-g{g}", robot_id=g, task=cfg.task, method=method, body=body,
               seed=derive_seed(seed, TAG_TRAIN, g),
               ppo=dataclasses.replace(cfg.ppo, **ppo),
               policy=dataclasses.asdict(dataclasses.replace(cfg.policy, **policy)),
               init_weights=init_weights, init_seed=derive_seed(seed, TAG_INIT, g))


def job_key(job) -> str:
    """Return a job's identity: everything its result depends on (not its name)."""
    from codesign_ros import weights
    payload = job.to_json(1.0, "0" * 32, "0" * 16 + "." + "0" * 32)
    for k in ("job_id", "robot_id", "lease_timeout_s", "run_id", "lease_token", "schema"):
        payload.pop(k)
    if job.init_weights is not None:
        payload["init_sha256"] = weights.data_sha256(job.init_weights)
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()[:24]


def run_job(job, jobs_dir: Path, expect_fitness: float | None = None) -> dict:
    """Train ``job`` (or take its stored weights); return its record. Weights go to jobs_dir."""
    from codesign_ros.evolution import train_job
    from codesign_ros.fsutil import atomic_write_bytes
    key = job_key(job)
    path = jobs_dir / f"{key}.safetensors"
    res = train_job(job)
    if expect_fitness is not None and res.fitness != expect_fitness:
        raise RuntimeError(f"job {job.job_id} trained again gave fitness {res.fitness!r}, its "
                           f"record says {expect_fitness!r}")
    atomic_write_bytes(path, res.weights)
    return {"key": key, "method": job.method, "initial_return": res.initial_return,
            "fitness": res.fitness, "curve": [[e["update"], e["eval_return"]] for e in res.curve],
            "env_steps": res.env_steps, "wall_s": round(res.wall_time, 1)}


def run_chain(spec: dict) -> dict:
    """One chain of one method, and its fresh controls where ``spec['controls']``. Resumable."""
    import torch

    from codesign_ros import weights
    from codesign_ros.config import config_from_dict
    from codesign_ros.fsutil import atomic_write_json
    from codesign_ros.inheritance import map_weights
    torch.set_num_threads(1)
    cfg = config_from_dict(spec["config"])
    name, seed = spec["method"], spec["seed"]
    out, jobs_dir = Path(spec["path"]), Path(spec["jobs_dir"])
    jobs_dir.mkdir(parents=True, exist_ok=True)
    bodies = chain_bodies(spec["start_body"], seed, spec["generations"])
    inherits = controller(name)[3]
    record = json.loads(out.read_text()) if out.exists() else {
        "task": cfg.task, "method": name, "start": spec["start"], "seed": seed,
        "updates": cfg.ppo.num_updates, "control": control_of(name), "generations": []}
    gens = record["generations"]

    def job_at(g: int):
        """Return generation g's job, its inherited weights rebuilt from the recorded parent."""
        return make_job(cfg, name, bodies[g], seed, g, inherited(g) if inherits and g else None)

    def inherited(g: int) -> bytes:
        """Return generation g-1's best-evaluation weights mapped to generation g's body."""
        path = jobs_dir / f"{gens[g - 1]['key']}.safetensors"
        if not path.exists():  # trained elsewhere: trained again here (deterministic)
            parent_job = job_at(g - 1)
            if job_key(parent_job) != gens[g - 1]["key"]:
                raise RuntimeError(f"{out}: generation {g - 1} rebuilt is another job")
            run_job(parent_job, jobs_dir, expect_fitness=gens[g - 1]["fitness"])
        parent = weights.load(path)
        child = map_weights(parent, parent.body, bodies[g], cfg.task,
                            seed=make_job(cfg, name, bodies[g], seed, g, None).init_seed)
        return weights.to_bytes(child, {})

    for g in range(len(gens), spec["generations"] + 1):
        entry = {"generation": g, "body": bodies[g].key, **run_job(job_at(g), jobs_dir)}
        if spec["controls"] and inherits and g > 0:
            entry["fresh"] = run_job(make_job(cfg, control_of(name), bodies[g], seed, g, None),
                                     jobs_dir)
        gens.append(entry)
        atomic_write_json(out, record)
    return record


def chain_path(out: Path, task: str, start: str, seed: int, name: str) -> Path:
    return out / task / f"{start}-seed{seed}" / f"{name.replace('/', '_')}.json"


def controls(out: Path, rec: dict) -> list[dict | None]:
    """Return each generation's fresh control of chain ``rec`` (its own or its control's)."""
    gens = rec["generations"]
    if not controller(rec["method"])[3]:
        return list(gens)  # mlp: trained fresh every generation, its own control
    other = chain_path(out, rec["task"], rec["start"], rec["seed"], rec["control"])
    theirs = json.loads(other.read_text())["generations"] if other.exists() and \
        rec["control"] != rec["method"] else []
    got = []
    for g, e in enumerate(gens):
        if g == 0:
            got.append(e)  # generation 0 is fresh for every method
        elif "fresh" in e:
            got.append(e["fresh"])
        else:
            got.append(theirs[g] if g < len(theirs) else None)
    return got


def summarize(out: Path, tasks, methods) -> tuple[dict, str]:
    """Fitness by generation per task and method against the fresh controls (module doc)."""
    recs = [json.loads(p.read_text()) for p in sorted(out.glob("*/*/*.json"))]
    summary: dict = {"tasks": {}}
    lines = ["| task | method | chains | generation | fitness (95% interval) | fresh control | "
             "chain - control (95% interval) | jump-start (95% interval) |",
             "|---|---|---|---|---|---|---|---|"]
    for task in tasks:
        for name in methods:
            rs = [r for r in recs if r["task"] == task and canonical(r["method"]) == name]
            if not rs:
                continue
            n_gen = min(len(r["generations"]) for r in rs)
            ctrl = [controls(out, r) for r in rs]
            rows = []
            for g in range(n_gen):
                fit = [r["generations"][g]["fitness"] for r in rs]
                pairs = [(r["generations"][g], c[g]) for r, c in zip(rs, ctrl) if c[g]]
                row = {"generation": g, "chains": len(rs),
                       "fitness": _interval(fit), "per_chain": fit,
                       "control": _interval([c["fitness"] for _, c in pairs]),
                       "difference": _interval([e["fitness"] - c["fitness"] for e, c in pairs]),
                       "jump_start": _interval([e["initial_return"] - c["initial_return"]
                                                for e, c in pairs]) if g else None}
                rows.append(row)
                lines.append(f"| {task} | {name} | {len(rs)} | {g} | {_fmt(row['fitness'])} | "
                             f"{_fmt(row['control'])} | {_fmt(row['difference'])} | "
                             f"{_fmt(row['jump_start'])} |")
            summary["tasks"].setdefault(task, {})[name] = rows
    return summary, "\n".join(lines) + "\n"


def _interval(values) -> dict | None:
    if not values:
        return None
    m, lo, hi = interval95(values)
    return {"mean": m, "low": lo, "high": hi, "n": len(values)}


def _fmt(x) -> str:
    if x is None:
        return "—"
    if x["n"] < 2:
        return f"{x['mean']:.3f}"
    return f"{x['mean']:.3f} [{x['low']:.3f}, {x['high']:.3f}]"


def plot(summary: dict, path: Path) -> None:
    """Fitness by generation, each method against its control.

    Per method: the mean over chains (solid) with its 95% band, each chain (thin), and the
    fresh control's mean (dotted).
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    tasks = list(summary["tasks"])
    if not tasks:
        return
    fig, axes = plt.subplots(1, len(tasks), figsize=(6 * len(tasks), 4), squeeze=False)
    for ax, task in zip(axes[0], tasks):
        seen = [v for rows in summary["tasks"][task].values() for r in rows
                for v in r["per_chain"]]
        pad = 0.1 * (max(seen) - min(seen) + 1e-9)
        ax.set_ylim(min(seen) - pad, max(seen) + pad)  # the chains' range: bands may go past
        for k, (name, rows) in enumerate(summary["tasks"][task].items()):
            colour = f"C{k}"
            g = [r["generation"] for r in rows]
            for key, style, label in (("fitness", "-", name), ("control", ":", None)):
                vals = [r[key] for r in rows]
                if any(v is None for v in vals):
                    continue
                mean = [v["mean"] for v in vals]
                ax.plot(g, mean, style, color=colour, label=label)
                if key == "fitness" and all(v["n"] > 1 for v in vals):
                    ax.fill_between(g, [v["low"] for v in vals], [v["high"] for v in vals],
                                    color=colour, alpha=0.1)
                    for chain in zip(*[r["per_chain"] for r in rows]):
                        ax.plot(g, chain, "-", color=colour, lw=0.6, alpha=0.5)
        ax.set_title(f"{task}: inherited (mean, 95% band, each chain) vs fresh control "
                     "(dotted)", fontsize=9)
        ax.set_xlabel("generation")
        ax.set_ylabel("fitness after T updates")
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> dict:
    from codesign_ros.config import load_config
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", default="Walker-v0,Carrier-v1")
    ap.add_argument("--methods", default=",".join(METHODS))
    ap.add_argument("--generations", type=int, default=6)
    ap.add_argument("--updates", type=int, default=20, help="PPO updates per generation (T)")
    ap.add_argument("--every", type=int, default=10, help="updates between evaluations")
    ap.add_argument("--seeds", default="0")
    ap.add_argument("--random-bodies", type=int, default=2)
    ap.add_argument("--config", help="a run config whose ppo, policy and body_shape to use")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--out", default=str(ROOT / "results" / "lineage"))
    ap.add_argument("--summary-only", action="store_true")
    args = ap.parse_args(argv)
    tasks, methods = args.tasks.split(","), args.methods.split(",")
    for name in methods:
        try:
            controller(name)
        except ValueError as exc:
            ap.error(str(exc))
    out = Path(args.out)
    if not args.summary_only:
        specs = []
        for seed in map(int, args.seeds.split(",")):
            for task in tasks:
                base = load_config(args.config, task=task)
                cfg = base.replace(ppo=dataclasses.replace(
                    base.ppo, num_updates=args.updates, eval_interval=args.every))
                for start, body in start_bodies(cfg.body_shape, args.random_bodies).items():
                    for name in methods:
                        specs.append({
                            "config": cfg.to_dict(), "method": name, "seed": seed,
                            "start": start, "start_body": body,
                            "generations": args.generations,
                            "controls": name != "mlp-transfer" or "mlp" not in methods,
                            "path": str(chain_path(out, task, start, seed, name)),
                            "jobs_dir": str(out / "jobs")})
        print(f"{len(specs)} chains of {args.generations + 1} generations, {args.jobs} at a "
              "time", flush=True)
        start_t = time.perf_counter()
        with mp.get_context("spawn").Pool(args.jobs, maxtasksperchild=1) as pool:
            for k, rec in enumerate(pool.imap_unordered(run_chain, specs)):
                fits = " ".join(f"{e['fitness']:.2f}" for e in rec["generations"])
                print(f"[{k + 1}/{len(specs)} {time.perf_counter() - start_t:.0f}s] "
                      f"{rec['task']} {rec['method']} {rec['start']} seed {rec['seed']}: "
                      f"{fits}", flush=True)
    summary, md = summarize(out, tasks, methods)
    write_summary(out, summary, md)
    plot(summary, out / "fitness.png")
    return summary


if __name__ == "__main__":
    main()
