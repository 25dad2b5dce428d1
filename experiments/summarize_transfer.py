"""Tables and curves of the transfer experiment (experiments/transfer.py) from its JSON files.

    python experiments/summarize_transfer.py results/transfer/*.json --out results/transfer/summary

Prints a Markdown table per task: per arm, the children's return before fine-tuning (the
jump-start) and their best return after it, mean +- std over children, and each arm's advantage
over its scratch counterpart; writes SUMMARY.md, SUMMARY.png and SUMMARY.svg (learning curves,
mean +- std over children, one panel per task).
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

ARMS = ("gat-mapweights", "gat-scratch", "mlp-transfer", "mlp-scratch")
COLORS = {"gat-mapweights": "tab:blue", "gat-scratch": "tab:cyan",
          "mlp-transfer": "tab:red", "mlp-scratch": "tab:gray"}


def _children(result: dict) -> list[dict]:
    return [c for p in result["parents"] for c in p["children"]]


def table(result: dict) -> str:
    kids = _children(result)
    a = result["args"]
    lines = [f"**{result['task']}**: {len(result['parents'])} parents trained "
             f"{a['parent_updates']} PPO updates each, {len(kids)} children fine-tuned "
             f"{a['child_updates']} updates from each start (mean ± std over children).", "",
             "| parent | initial | after training |", "|---|---|---|"]
    for i, p in enumerate(result["parents"]):
        for method, m in p["models"].items():
            lines.append(f"| {i} `{p['body']}` {method} | {m['initial_return']:.3f} | "
                         f"{m['fitness']:.3f} |")
    lines += ["", "| arm | jump-start (return before fine-tuning) | best return after | "
              "jump-start minus scratch |", "|---|---|---|---|"]
    for arm in ARMS:
        init = np.array([c["arms"][arm]["initial_return"] for c in kids])
        best = np.array([c["arms"][arm]["fitness"] for c in kids])
        base = arm.split("-")[0] + "-scratch"
        diff = init - np.array([c["arms"][base]["initial_return"] for c in kids])
        gap = "" if arm == base else f"{diff.mean():+.3f} ± {diff.std():.3f}"
        lines.append(f"| {arm} | {init.mean():.3f} ± {init.std():.3f} | "
                     f"{best.mean():.3f} ± {best.std():.3f} | {gap} |")
    return "\n".join(lines)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("files", nargs="+")
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    results = [json.loads(Path(f).read_text()) for f in args.files]
    results = [r for r in results if _children(r)]
    md = "\n\n".join(table(r) for r in results)
    print(md)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".md").write_text(md + "\n")
    fig, axes = plt.subplots(1, len(results), figsize=(4.2 * len(results), 3.4), squeeze=False)
    for ax, r in zip(axes[0], results):
        for arm in ARMS:
            curves = np.array([[ret for _, ret in c["arms"][arm]["curve"]]
                               for c in _children(r)])
            x = [u for u, _ in _children(r)[0]["arms"][arm]["curve"]]
            mean, std = curves.mean(0), curves.std(0)
            ax.plot(x, mean, marker="o", ms=3, color=COLORS[arm], label=arm)
            ax.fill_between(x, mean - std, mean + std, color=COLORS[arm], alpha=0.07)
        ax.set_title(r["task"])
        ax.set_xlabel("PPO updates of fine-tuning")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("evaluation return (mean ± std)")
    axes[0][-1].legend(fontsize=8)
    fig.tight_layout()
    for ext in ("png", "svg"):
        fig.savefig(out.with_suffix(f".{ext}"), dpi=130)
    print(f"wrote {out.with_suffix('.md')}, .png, .svg")


if __name__ == "__main__":
    main()
