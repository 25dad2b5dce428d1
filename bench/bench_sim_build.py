"""The bare simulator of this environment against another one's (EvoGym built another way).

    python bench/bench_sim_build.py OTHER_PYTHON [--steps 3000] [--rounds 5]

Both interpreters play the same steps: Thrower-v0 with bench_ppo's body, actions from one seeded
stream, the episode reset with the same seeds; only ``sim.step()`` is timed. The rounds
alternate between the two interpreters, and the ratio of their median times is printed, with how
far the other build's robot ends from this one's (a build with other compiler flags may round
otherwise, and then its runs are not bit-identical with this one's). The other environment needs
only numpy, gymnasium and its EvoGym, e.g. one made by

    CODESIGN_ROS_VENV=/tmp/native CODESIGN_ROS_EVOGYM_CXXFLAGS="-O3 -march=native" bash \
scripts/setup_env.sh
"""
from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
from pathlib import Path

BODY = [[3, 3, 3, 3, 3], [3, 3, 3, 3, 3], [3, 3, 0, 3, 3], [3, 3, 0, 3, 3], [3, 3, 0, 3, 3]]


def play(steps: int) -> dict:
    """Play ``steps`` seeded steps here; return the time inside sim.step() and the end state."""
    import contextlib
    import io
    import time
    import warnings

    import numpy as np
    with warnings.catch_warnings(), contextlib.redirect_stdout(io.StringIO()):
        warnings.simplefilter("ignore")
        import evogym.envs  # noqa: F401
        import gymnasium as gym
        from evogym.sim import EvoSim
        env = gym.make("Thrower-v0", body=np.array(BODY), disable_env_checker=True)
    spent = [0.0]
    step = EvoSim.step

    def timed(sim):
        t0 = time.perf_counter()
        out = step(sim)
        spent[0] += time.perf_counter() - t0
        return out

    EvoSim.step = timed
    rng = np.random.default_rng(0)
    episode = 0
    env.reset(seed=episode)
    sim = env.unwrapped
    with contextlib.redirect_stdout(io.StringIO()):
        for _ in range(steps):
            action = rng.uniform(0.6, 1.6, size=sim.get_actuator_indices("robot").size)
            _, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                episode += 1
                env.reset(seed=episode)
    end = sim.object_pos_at_time(sim.get_time(), "robot")
    return {"seconds": spent[0], "steps": steps, "end": end.tolist(), "episodes": episode + 1}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("other_python", nargs="?", help="the other environment's python")
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        print(json.dumps(play(args.steps)))
        return {}
    if not args.other_python:
        ap.error("give the other environment's python")
    times: dict[str, list[float]] = {"this": [], "other": []}
    ends = {}
    for _ in range(args.rounds):
        for name, python in (("this", sys.executable), ("other", args.other_python)):
            out = subprocess.run([python, str(Path(__file__).resolve()), "--child", "--steps",
                                  str(args.steps)], capture_output=True, text=True, check=True)
            got = json.loads(out.stdout.splitlines()[-1])
            times[name].append(got["seconds"] / got["steps"])
            ends[name] = got["end"]
    import numpy as np
    diff = float(np.max(np.abs(np.array(ends["this"]) - np.array(ends["other"]))))
    result = {name: round(1000 * statistics.median(t), 4) for name, t in times.items()}
    result = {"ms_per_step_this": result["this"], "ms_per_step_other": result["other"],
              "ratio_other_this": round(statistics.median(times["other"]) /
                                        statistics.median(times["this"]), 3),
              "max_abs_end_position_difference": diff, "steps": args.steps,
              "rounds": args.rounds}
    return result


if __name__ == "__main__":
    r = main()
    if r:
        print(json.dumps(r, indent=1))
        print(f"sim.step(): this build {r['ms_per_step_this']:.3f} ms, the other "
              f"{r['ms_per_step_other']:.3f} ms, ratio {r['ratio_other_this']:.3f}; the robot "
              f"ends {r['max_abs_end_position_difference']:.3g} apart")
