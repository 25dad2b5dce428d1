"""How fast each controller learns: MLP and the GAT variants, several bodies and seeds, one budget.

    python bench/learning_compare.py [--jobs 2] [--out results/learning_compare]
    python bench/learning_compare.py --summary-only      # the table of what has run so far

Every (task, variant, body, seed) trains one robot from a fresh policy with the default PPO
settings for --updates updates (512 env steps each) and evaluates the deterministic policy (the
Gaussian mean, what fitness measures) at updates 0, --every, 2 --every, ... Bodies: the
two-legged walker of the learning test and --random-bodies random 5x5 bodies (the same for every
task and variant). Each run writes one JSON file under OUT/runs/ (and the trained robot's
weights beside it, git-ignored: the parents of experiments/transfer.py), and a run whose JSON
exists is not repeated, so an interrupted benchmark resumes; runs are ordered seed by seed, so a
partial benchmark holds whole seeds. The summary prints, per task and variant, the mean and std over
bodies x seeds of the deterministic return at each evaluation, the ratio of the mean at the last
update to the MLP's, and the ratio of the mean gain over update 0 to the MLP's (returns on
Carrier-v1 start negative, where the plain ratio means nothing and is left out), and the best
evaluation (what fitness measures) with its gain over update 0 as a ratio to the MLP's, and
writes OUT/summary.md and summary.json.

Variants are a method plus PolicyConfig (and PPOConfig) keys (codesign_ros/variants.py);
`gat-local/rows` and `gat-global/rows` are the paper's controllers, `gat-moments` the project's;
the default set leaves out the extra levers. Runs stored under a variant's legacy label
(`gat-local_rows+node-norm+moments`) are read, and skipped, under its name (`gat-moments`).
"""
from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import time
from pathlib import Path

import numpy as np

from codesign_ros.protocol import CANDIDATE_UPDATES, learning_check
from codesign_ros.stats import interval95, mean_std, sample_std, write_summary
from codesign_ros.variants import (
    DEFAULT_VARIANTS,
    VARIANTS,
    WALKER_BODY,
    canonical,
    check_variants,
    labels,
    variant,
)

TASKS = ("Walker-v0", "Carrier-v1")


def bodies(n_random: int, seed: int = 2026) -> dict[str, np.ndarray]:
    from codesign_ros.morphology import random_body
    rng = np.random.default_rng(seed)
    out = {"walker": WALKER_BODY}
    for k in range(n_random):
        out[f"random{k}"] = random_body((5, 5), rng)
    return out


def run_path(out: Path, task: str, name: str, body: str, seed: int) -> Path:
    """Return the JSON of a run: where it is stored (under a legacy label too), else where new."""
    paths = [out / "runs" / task / lab / f"{body}-seed{seed}.json" for lab in labels(name)]
    return next((p for p in paths if p.exists()), paths[0])


def train_one(spec: dict) -> dict:
    """One robot: fresh policy, PPO, the curve of deterministic returns. Writes spec['path']."""
    import torch

    from codesign_ros import weights
    from codesign_ros.diagnostics import state_dependence
    from codesign_ros.fsutil import atomic_write_json
    from codesign_ros.policies import PolicyConfig, make_actor_critic
    from codesign_ros.ppo import PPOConfig, derive_seed, evaluation_seed, train_ppo
    torch.set_num_threads(1)
    method, overrides, ppo_keys = variant(spec["variant"])
    body = np.array(spec["body_array"])
    model = make_actor_critic(method, body, spec["task"], PolicyConfig(**overrides),
                              seed=derive_seed(spec["seed"], 7))
    # episode_steps 0: the task's own episodes (a shorter one is a quick look, not a result)
    cfg = PPOConfig(num_updates=spec["updates"], eval_interval=spec["every"],
                    **{"episode_steps": spec.get("episode_steps", 0), **ppo_keys})
    diagnosis = []  # the state dependence of the policy at each evaluation (diagnostics.py)

    def on_eval(entry):  # its own environment, no random draws: training is unchanged
        diagnosis.append({"update": entry["update"], **state_dependence(
            model, evaluation_seed(spec["seed"]), cfg.action_mode, cfg.episode_steps or None,
            cfg.task_layer)})

    res = train_ppo(model, spec["task"], cfg, seed=spec["seed"], on_eval=on_eval)
    # the trained robot (its best evaluation's weights), a parent for experiments/transfer.py
    weights.save(model, Path(spec["path"]).with_suffix(".safetensors"), {
        "fitness": repr(res.fitness), "eval_update": res.best_update,
        "eval_seed": evaluation_seed(spec["seed"]), "action_mode": cfg.action_mode,
        "torch_threads": cfg.torch_threads})
    result = {k: spec[k] for k in ("task", "variant", "body", "seed", "updates", "every")}
    if cfg.episode_steps:
        result["episode_steps"] = cfg.episode_steps
    result.update(method=method, policy=overrides, ppo=ppo_keys, body_rows=body.tolist(),
                  curve=[[e["update"], e["eval_return"]] for e in res.curve],
                  train_return=[[e["update"], e["train_return"]] for e in res.curve],
                  wall_s=round(res.wall_time, 1), sim_steps=res.sim_steps,
                  state_dependence=diagnosis)
    if spec.get("expect_curve") is not None and spec["expect_curve"] != result["curve"]:
        # kept, and said in the run's line and the summary: a rerun must reproduce its run
        result["stored_curve_differs"] = spec["expect_curve"]
    atomic_write_json(spec["path"], result)
    return result


def load_runs(out: Path, bodies=None, seeds=None, diagnosed=False) -> list[dict]:
    """Return the stored runs under ``out``, of these bodies and seeds only where given."""
    runs = [json.loads(p.read_text()) for p in sorted((out / "runs").glob("*/*/*.json"))]
    for r in runs:  # a legacy label is read under the variant's name
        r["variant"] = canonical(r["variant"])
    return [r for r in runs if (bodies is None or r["body"] in bodies)
            and (seeds is None or r["seed"] in seeds)
            and (not diagnosed or "state_dependence" in r)]


def summarize(out: Path, variants, tasks, bodies=None, seeds=None) -> tuple[dict, str]:
    """Summarize the runs under ``out``: return the summary and its markdown table.

    Per task and variant: mean and sample std over runs of the deterministic return at each
    evaluation, and two comparisons with the MLP at the last update: the ratio of mean returns
    (meaningful where returns are positive) and the ratio of mean gains over update 0 (what
    learning added; meaningful where returns start negative, as on Carrier-v1).
    """
    runs = load_runs(out, bodies, seeds)
    updates = sorted({u for r in runs for u, _ in r["curve"]})
    table: dict = {}
    for r in runs:
        table.setdefault(r["task"], {}).setdefault(r["variant"], []).append(r)
    summary: dict = {"tasks": {}}
    lines = ["| task | variant | runs | " + " | ".join(f"update {u}" for u in updates)
             + " | last / MLP | gain / MLP gain | best (fitness) | best gain / MLP's | "
             "last - MLP's, paired (95% interval) |",
             "|---|---|---|" + "---|" * len(updates) + "---|---|---|---|---|"]
    for task in tasks:
        per = table.get(task, {})
        mlp = _last_and_gain(per.get("mlp", []))
        mlp_best_gain = float(np.mean([max(v for _, v in r["curve"]) - r["curve"][0][1]
                                       for r in per["mlp"]])) if per.get("mlp") else None
        summary["tasks"][task] = {}
        for vname in variants:
            rs = per.get(vname, [])
            if not rs:
                continue
            stats = {}
            for u in updates:
                vals = [v for r in rs for uu, v in r["curve"] if uu == u]
                if vals:
                    stats[u] = (float(np.mean(vals)), sample_std(vals), len(vals))
            last, gain = _last_and_gain(rs)
            ratio = last / mlp[0] if mlp[0] else None
            gain_ratio = gain / mlp[1] if mlp[1] else None
            best = [max(v for _, v in r["curve"]) for r in rs]
            best_gain = float(np.mean([max(v for _, v in r["curve"]) - r["curve"][0][1]
                                       for r in rs]))
            best_ratio = best_gain / mlp_best_gain if mlp_best_gain else None
            paired = _paired_to_mlp(rs, per.get("mlp", []))
            if not (mlp[0] or 0) > 0:
                ratio = None  # a ratio of returns means nothing where the MLP's is not positive
            summary["tasks"][task][vname] = {
                "runs": len(rs), "bodies": sorted({r["body"] for r in rs}),
                "seeds": sorted({r["seed"] for r in rs}),
                "return": {str(u): {"mean": m, "std": sd, "n": n}
                           for u, (m, sd, n) in stats.items()},
                "last_over_mlp": ratio, "gain_over_mlp_gain": gain_ratio,
                "best": {"mean": float(np.mean(best)), "std": sample_std(best)},
                "best_gain_over_mlp_best_gain": best_ratio,
                "last_minus_mlp_paired": paired,
                "wall_s_mean": float(np.mean([r["wall_s"] for r in rs]))}
            cells = [f"{stats[u][0]:.2f} ± {stats[u][1]:.2f}" if u in stats else "—"
                     for u in updates]
            lines.append(f"| {task} | {vname} | {len(rs)} | " + " | ".join(cells)
                         + f" | {_fmt(ratio)} | {_fmt(gain_ratio)} | {np.mean(best):.2f} ± "
                         f"{sample_std(best):.2f} | {_fmt(best_ratio)} | {_fmt_paired(paired)} |")
    return summary, "\n".join(lines) + "\n"


def summarize_diagnosis(out: Path, variants, tasks, bodies=None,
                        seeds=None) -> tuple[dict, str]:
    """Summarize the state dependence of each policy at its last evaluation (diagnostics.py).

    Per task and variant, over the runs that recorded it: the gain of the deterministic return
    over update 0; each actuator's std over time of the action mean (averaged); the share of
    that movement kept when the body's configuration is frozen at its time mean, and the same
    share of the pooled vector g's movement; for g and the head's last hidden layer, std over
    time against std across units;
    and the correlation over runs between the gain and the action's std over time.
    """
    runs = load_runs(out, bodies, seeds, diagnosed=True)
    lines = ["| task | variant | runs | gain | action std over time | kept, configuration "
             "frozen | g kept, frozen | g: time / units | hidden: time / units | "
             "corr(gain, action std) |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    summary: dict = {"tasks": {}}
    for task in tasks:
        for vname in variants:
            rs = [r for r in runs if r["task"] == task and r["variant"] == vname]
            if not rs:
                continue
            last = [r["state_dependence"][-1] for r in rs]
            gain = np.array([r["curve"][-1][1] - r["curve"][0][1] for r in rs])
            act = np.array([d["action_std_time"] for d in last])
            kept = np.array([d["action_std_time_frozen"] / d["action_std_time"]
                             if d["action_std_time"] > 0 else np.nan for d in last])
            split = {k: np.array([d[k]["ratio"] for d in last if k in d and d[k]["ratio"]])
                     for k in ("pooled", "hidden")}
            g_kept = np.array([d["pooled"]["std_time_frozen"] / d["pooled"]["std_time"]
                               for d in last if "pooled" in d and d["pooled"]["std_time"] > 0])
            corr = float(np.corrcoef(gain, act)[0, 1]) if len(rs) > 2 and act.std() > 0 \
                and gain.std() > 0 else None
            row = {"runs": len(rs), "gain": mean_std(gain), "action_std_time": mean_std(act),
                   "kept_frozen": mean_std(kept), "pooled_kept_frozen": mean_std(g_kept),
                   "pooled_ratio": mean_std(split["pooled"]),
                   "hidden_ratio": mean_std(split["hidden"]), "corr_gain_action_std": corr,
                   "per_run": [{"body": r["body"], "seed": r["seed"], "gain": float(g),
                                "action_std_time": float(a), "kept_frozen": float(k)}
                               for r, g, a, k in zip(rs, gain, act, kept)]}
            summary["tasks"].setdefault(task, {})[vname] = row
            cells = [_fmt_ms(row[k]) for k in ("gain", "action_std_time", "kept_frozen",
                                               "pooled_kept_frozen", "pooled_ratio",
                                               "hidden_ratio")]
            lines.append(f"| {task} | {vname} | {len(rs)} | " + " | ".join(cells)
                         + f" | {_fmt(corr)} |")
    differ = [f"{r['task']} {r['variant']} {r['body']} seed {r['seed']}" for r in runs
              if "stored_curve_differs" in r]
    if differ:
        lines.append(f"\nReruns that did not reproduce their stored curve: {', '.join(differ)}")
    summary["reruns_not_reproduced"] = differ
    return summary, "\n".join(lines) + "\n"


def _fmt_ms(m) -> str:
    return "—" if m is None else f"{m['mean']:.3f} ± {m['std']:.3f}"


def _paired_to_mlp(rs, mlp) -> dict | None:
    """Mean and 95% t-interval of (last return - the MLP's) over the same bodies and seeds."""
    theirs = {(r["body"], r["seed"]): r["curve"][-1][1] for r in mlp}
    diffs = [r["curve"][-1][1] - theirs[(r["body"], r["seed"])] for r in rs
             if (r["body"], r["seed"]) in theirs]
    if len(diffs) < 2 or rs is mlp:
        return None
    m, lo, hi = interval95(diffs)
    return {"mean": m, "low": lo, "high": hi, "n": len(diffs)}


def _fmt_paired(p) -> str:
    return "—" if p is None else f"{p['mean']:+.2f} [{p['low']:+.2f}, {p['high']:+.2f}]"


def _last_and_gain(rs) -> tuple[float | None, float | None]:
    """Mean return at each run's last evaluation, and mean gain over its first."""
    if not rs:
        return None, None
    return (float(np.mean([r["curve"][-1][1] for r in rs])),
            float(np.mean([r["curve"][-1][1] - r["curve"][0][1] for r in rs])))


def _fmt(x) -> str:
    return "—" if x is None else f"{x:.2f}"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", default=",".join(TASKS))
    ap.add_argument("--variants", default=",".join(DEFAULT_VARIANTS),
                    help=f"of: {', '.join(VARIANTS)}")
    ap.add_argument("--seeds", default="0,1,2",
                    help="seeds to run and to summarise; other than 0,1,2 the summary is "
                         "written as OUT/summary-seeds<list>.md/json")
    ap.add_argument("--random-bodies", type=int, default=2)
    ap.add_argument("--updates", type=int, default=60)
    ap.add_argument("--every", type=int, default=20)
    ap.add_argument("--episode-steps", type=int, default=0,
                    help="steps per episode in training and evaluations; 0 (the default): the "
                         "task's own. Shorter episodes are a quick look: their returns are not "
                         "comparable with full ones, so give them an --out of their own")
    ap.add_argument("--jobs", type=int, default=2, help="runs in parallel (one core each)")
    ap.add_argument("--out", default="results/learning_compare")
    ap.add_argument("--summary-only", action="store_true")
    ap.add_argument("--diagnose", action="store_true",
                    help="also rerun stored runs that lack the state-dependence measures "
                         "(each rerun must give its stored curve again)")
    ap.add_argument("--check", action="store_true",
                    help="the co-design protocol's learning check per task (codesign_ros/"
                         "protocol.py): the smallest update count of 60-120 at which a fresh "
                         "MLP's mean gain has a 95%% interval above zero; OUT/check.json")
    ap.add_argument("--summary-bodies", help="summarise only these bodies (e.g. walker); "
                                             "written as OUT/summary-<bodies>.md/json")
    args = ap.parse_args(argv)
    tasks, variants = args.tasks.split(","), args.variants.split(",")
    try:
        variants = check_variants(variants)
    except ValueError as exc:
        ap.error(str(exc))
    if args.episode_steps < 0:
        ap.error(f"--episode-steps must be >= 0 (0: the task's own), not {args.episode_steps}")
    out = Path(args.out)
    seeds = [int(s) for s in args.seeds.split(",")]
    if not args.summary_only:
        specs = []
        for seed in seeds:
            for bname, body in bodies(args.random_bodies).items():
                for task in tasks:
                    for vname in variants:
                        path = run_path(out, task, vname, bname, seed)
                        expect = None
                        if path.exists():
                            stored = json.loads(path.read_text())
                            if not args.diagnose or "state_dependence" in stored:
                                continue
                            expect = stored["curve"]  # the rerun must give the same curve
                        specs.append({"task": task, "variant": vname, "body": bname,
                                      "body_array": body.tolist(), "seed": seed,
                                      "updates": args.updates, "every": args.every,
                                      "episode_steps": args.episode_steps,
                                      "path": str(path), "expect_curve": expect})
        print(f"{len(specs)} runs to do, {args.jobs} at a time", flush=True)
        start = time.perf_counter()
        with mp.get_context("spawn").Pool(args.jobs, maxtasksperchild=1) as pool:
            for k, r in enumerate(pool.imap(train_one, specs)):
                print(f"[{k + 1}/{len(specs)} {time.perf_counter() - start:.0f}s] {r['task']} "
                      f"{r['variant']} {r['body']} seed {r['seed']}: "
                      + " ".join(f"{u}:{v:.2f}" for u, v in r["curve"])
                      + f" ({r['wall_s']:.0f}s)"
                      + (f" NOT THE STORED CURVE {r['stored_curve_differs']}"
                         if "stored_curve_differs" in r else ""), flush=True)
    only = args.summary_bodies.split(",") if args.summary_bodies else None
    suffix = (f"-{'-'.join(only)}" if only else "") + (
        "" if seeds == [0, 1, 2] else f"-seeds{'-'.join(map(str, seeds))}")
    summary, md = summarize(out, variants, tasks, only, seeds)
    write_summary(out, summary, md, "summary" + suffix)
    diagnosis, md = summarize_diagnosis(out, variants, tasks, only, seeds)
    if diagnosis["tasks"]:
        write_summary(out, diagnosis, md, "diagnosis" + suffix)
    if args.check:
        learning_check_report(out, tasks, only, seeds, suffix)
    return summary


def learning_check_report(out: Path, tasks, bodies, seeds, suffix: str = "") -> dict:
    """Apply the learning check to each task's fresh-MLP runs; write OUT/check<suffix>.json/md."""
    runs = load_runs(out, bodies, seeds)
    report, lines = {}, ["| task | MLP runs | " + " | ".join(
        f"gain at {u} (95%)" for u in CANDIDATE_UPDATES) + " | updates |",
        "|---|---|" + "---|" * len(CANDIDATE_UPDATES) + "---|"]
    for task in tasks:
        mlp = [r for r in runs if r["task"] == task and r["variant"] == "mlp"]
        check = learning_check(mlp)
        report[task] = {"runs": len(mlp), **check}
        cells = [f"{g['mean']:+.3f} [{g['low']:+.3f}, {g['high']:+.3f}]"
                 if (g := check["gains"].get(u)) else "—" for u in CANDIDATE_UPDATES]
        lines.append(f"| {task} | {len(mlp)} | " + " | ".join(cells) + " | "
                     + (str(check["updates"]) if check["updates"] else "none up to 120") + " |")
    write_summary(out, report, "\n".join(lines) + "\n", "check" + suffix)
    return report


if __name__ == "__main__":
    main()
