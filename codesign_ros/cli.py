"""Command line.

python -m codesign_ros run --task T --method M --config C --out DIR [--rerun MODE]
python -m codesign_ros evaluate WEIGHTS.safetensors... [--task T] [--seed S] [--rerun M] [--check]
python -m codesign_ros plot RUN_DIR... --out FIG [--gallery GALLERY]
python -m codesign_ros filmstrip WEIGHTS.safetensors --out FILE.png [--gif FILE.gif] [--frames N]
python -m codesign_ros replay FILE.mcap [--rate R] [--loop] [--start S] [--rerun] ...
"""
from __future__ import annotations

import argparse
import json
import sys

from .config import ConfigError, load_config
from .policies import METHODS


def _run(args) -> int:
    from .evolution import default_out_dir, run_codesign
    from .viz import RunViz
    config = load_config(args.config, task=args.task, method=args.method, seed=args.seed)
    out = args.out or default_out_dir(config)
    print(f"co-design: {config.task} / {config.method}, seed {config.seed}, "
          f"{config.budget} robots, population {config.population_size}, "
          f"{config.ppo.num_updates} PPO updates per robot -> {out}", flush=True)
    with RunViz(out, args.rerun, args.rerun_url) as viz:
        def progress(message: str) -> None:
            print(message, flush=True)
            viz.sync()  # logs the generations finished since the last message

        summary = run_codesign(config, out, progress=progress)
        viz.sync()
        if viz.path is not None:
            viz.log_best_rollout()
            print(f"rerun: wrote {viz.path} (the best robot's rollout at the end)", flush=True)
    print(json.dumps({k: summary[k] for k in ("task", "method", "seed", "generations",
                                              "robots_trained", "best_fitness")}))
    return 0


def _evaluate(args) -> int:
    same = sum(_evaluate_one(path, args) for path in args.weights)
    if not args.check:
        return 0
    n = len(args.weights)
    print(f"{same} of {n} replay{'s' if n == 1 else ''} to {'its' if n == 1 else 'their'} "
          "recorded fitness", flush=True)
    return 0 if same == n else 1


def _evaluate_one(path: str, args) -> bool:
    """Play one file's episode and print its return; whether it is the recorded fitness."""
    from .filmstrip import FilmstripError, load
    from .ppo import evaluate_policy
    try:   # the file and the settings of its evaluation episode, checked (filmstrip.load)
        replay = load(path, task=args.task, seed=args.seed)
    except FilmstripError as exc:
        raise ConfigError(str(exc)) from exc
    model, seed, action_mode = replay.model, replay.seed, replay.action_mode
    ret, steps = evaluate_policy(model, seed, action_mode, replay.threads, replay.episode_steps)
    note = "" if replay.recorded is None else "  recorded fitness: the same" \
        if replay.recorded == ret else f"  recorded fitness {replay.recorded!r}: DIFFERENT"
    print(f"{path}: return {ret!r}  ({model.task}, {model.method}, body {model.body.key}, "
          f"seed {seed}, {steps} steps){note}", flush=True)
    if args.rerun != "off":
        from pathlib import Path

        from .viz import RunViz
        rrd = Path(args.rerun_file) if args.rerun_file and len(args.weights) == 1 \
            else Path(path).with_suffix(".rrd")
        with RunViz(rrd.parent, args.rerun, args.rerun_url, rrd=rrd) as viz:
            viz.log_rollout(model, name=Path(path).stem, seed=seed, action_mode=action_mode)
        print(f"rerun: wrote {rrd}", flush=True)
    return replay.recorded == ret


def _plot(args) -> int:
    from .plots import RunFolderError, figure_paths, plot_curves, plot_gallery
    try:
        curves = plot_curves(args.run_dirs, args.out)
        written = figure_paths(args.out)
        if args.gallery:
            plot_gallery(args.run_dirs, args.gallery)
            written += figure_paths(args.gallery)
    except RunFolderError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    for (task, method), c in curves.items():
        print(f"{task} / {method}: {len(c.runs)} runs; generation {c.generation[-1]}: best "
              f"{c.mean[-1]:.3f} +- {c.std[-1]:.3f} over {c.n[-1]} runs")
    print("wrote " + " ".join(str(p) for p in written))
    return 0


def _filmstrip(args) -> int:
    from . import filmstrip
    try:
        if args.frames < 1:
            raise filmstrip.FilmstripError(f"--frames must be >= 1, got {args.frames}")
        filmstrip.check_outputs(args.out, args.gif)
        replay = filmstrip.load(args.weights, task=args.task, seed=args.seed)
        episode = filmstrip.play(replay)
        written = [filmstrip.draw_strip(episode, args.out, args.frames)]
        if args.gif:
            written.append(filmstrip.draw_gif(episode, args.gif))
    except filmstrip.FilmstripError as exc:
        raise ConfigError(str(exc)) from exc
    except OSError as exc:   # an output path that cannot be written
        raise ConfigError(f"cannot write {exc.filename or 'the filmstrip'}: "
                          f"{exc.strerror or exc}") from exc
    model, recorded = replay.model, replay.recorded
    note = "" if recorded is None else "  recorded fitness: the same" \
        if recorded == episode.total else f"  recorded fitness {recorded!r}: DIFFERENT"
    print(f"{args.weights}: return {episode.total!r}  ({model.task}, {model.method}, body "
          f"{model.body.key}, seed {replay.seed}, {episode.steps} steps){note}", flush=True)
    print("wrote " + " ".join(str(p) for p in written))
    return 0


def _replay(args) -> int:
    # main() hands `replay` to the node's own parser (it also takes --ros-args); this is for
    # callers of build_parser() alone
    from .nodes.replay import run
    return run(["codesign_ros replay", *args.replay_argv])


def _rerun_options(parser, default: str, help: str) -> None:
    """--rerun MODE and --rerun-url, as the run and evaluate commands take them (viz.MODES)."""
    parser.add_argument("--rerun", choices=("off", "save", "spawn", "connect"), default=default,
                        help=help)
    parser.add_argument("--rerun-url", help="viewer for --rerun connect "
                                            "(default rerun+http://127.0.0.1:9876/proxy)")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m codesign_ros",
                                     description="Co-design of soft voxel robots in EvoGym.")
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="run (or resume) a single-process co-design")
    run.add_argument("--task", help="EvoGym task id (overrides the config)")
    run.add_argument("--method", help=" | ".join(METHODS))
    run.add_argument("--config", help="YAML run configuration (config/*.yaml)")
    run.add_argument("--seed", type=int, help="run seed (overrides the config)")
    run.add_argument("--out", help="output folder; an existing run resumes "
                                    "(default runs/<task>-<method>-seed<seed>)")
    _rerun_options(run, "save", "Rerun view of the run: save writes OUT/run.rrd (default); "
                   "spawn also starts a viewer, connect also streams to --rerun-url; off: none")
    run.set_defaults(func=_run)
    ev = sub.add_parser("evaluate", help="play one deterministic episode of each saved robot "
                                         "(robots/<id>.safetensors, best.safetensors) and "
                                         "print its return")
    ev.add_argument("weights", metavar="WEIGHTS", nargs="+",
                    help=".safetensors files of codesign_ros")
    ev.add_argument("--task", help="another EvoGym task with the same observations "
                                   "(default: the one in the file)")
    ev.add_argument("--seed", type=int, help="episode seed (default: the file's eval_seed, "
                                             "the robot's own evaluation episode)")
    _rerun_options(ev, "off", "also show the episode in Rerun: save writes --rerun-file, spawn "
                   "starts a viewer, connect streams to --rerun-url")
    ev.add_argument("--rerun-file", help="the .rrd written for a single WEIGHTS (default: "
                                         "each WEIGHTS with .rrd)")
    ev.add_argument("--check", action="store_true",
                    help="end with how many replay to their recorded fitness, and exit 1 unless "
                         "all do (a file with no recorded fitness for this episode does not)")
    ev.set_defaults(func=_evaluate)
    plot = sub.add_parser("plot", help="figures of run folders: best fitness per generation "
                                       "(mean +- std per method) and a gallery of best bodies")
    plot.add_argument("run_dirs", nargs="+", metavar="RUN_DIR", help="run folders (--out of run)")
    plot.add_argument("--out", required=True,
                      help="curves figure: writes OUT.png and OUT.svg")
    plot.add_argument("--gallery", help="also the best body of each run: GALLERY.png and .svg")
    plot.set_defaults(func=_plot)
    film = sub.add_parser("filmstrip", help="play a saved robot's evaluation episode (the one "
                                            "evaluate plays) and draw frames of it: a PNG "
                                            "strip and optionally a GIF")
    film.add_argument("weights", metavar="WEIGHTS", help="a .safetensors file of codesign_ros")
    film.add_argument("--out", required=True, help="the filmstrip image (FILE.png)")
    film.add_argument("--gif", help="also an animation of the episode (FILE.gif)")
    film.add_argument("--frames", type=int, default=8, help="frames in the strip (default 8)")
    film.add_argument("--task", help="another EvoGym task with the same observations "
                                     "(default: the one in the file)")
    film.add_argument("--seed", type=int, help="episode seed (default: the file's eval_seed)")
    film.set_defaults(func=_filmstrip)
    replay = sub.add_parser("replay", add_help=False,
                            help="play a rollout recording (MCAP) back on its ROS 2 topics, or "
                                 "show it in Rerun (replay --help: its options)")
    replay.add_argument("replay_argv", nargs=argparse.REMAINDER)
    replay.set_defaults(func=_replay)
    return parser


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["replay"]:
        from .nodes.replay import run
        return run(["python -m codesign_ros replay", *argv[1:]])
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted; rerun the same command to resume", file=sys.stderr)
        return 130
