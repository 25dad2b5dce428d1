"""The evolution manager under load: many simulated trainer workers, and what one message costs.

A real evolution_manager process (config/load.yaml: 5x5 GAT-Local robots, so jobs, inherited
weights and results have a real run's sizes; 10 s leases; rerun off; a budget it never reaches)
serves W simulated workers, spread over P load-generator processes (one rclpy node each). Each
simulated worker speaks the trainer worker's protocol (codesign_ros/nodes/trainer_worker.py):
it calls get_job every poll period while idle, claims a job with a heartbeat at once, sends a
heartbeat (state training) every second, stops a job whose holder the manager's status names as
another worker (codesign_ros/pool.py's rule), and after ``--train-s`` seconds publishes its result:
the job's untrained weights (the inherited ones, or a fresh actor-critic from the job's seed),
made into a result blob by the package's own JobResult, as train_job and the worker make it.

After a warm-up (``--warmup`` seconds, and until the manager has accepted a robot) the
benchmark measures for ``--seconds``, from the manager's status messages at
the window's two ends (the manager counts its callbacks' CPU time by kind, ``costs_us``) and
/proc/<pid>: robots accepted per minute, leases expired, duplicate results ignored, the
manager's CPU (% of one core) and peak RSS (VmHWM), the generators' own lateness (how late a
heartbeat left its generator: when it is seconds, the generator, not the manager, was the limit),
and the manager's CPU per message by kind. From those it estimates how many workers at 1-s
heartbeats one core serves (the formula is printed with its numbers).

    python bench/bench_manager_load.py [--workers 100,300] [--population 100,600] [--seconds 120]
        [--train-s 10] [--procs 4] [--domain 77] [--out load.json]
        [--manager-src DIR]   # the manager of another source tree (e.g. a commit's `git archive`)

Every process runs with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST on its own ROS domain
(``--domain``); each is stopped by its PID.
"""
from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import re
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CONFIG = str(ROOT / "config" / "load.yaml")
CLK_TCK = os.sysconf("SC_CLK_TCK")


def _proc_cpu_s(pid: int) -> float:
    """User + system CPU seconds of process ``pid`` (all its threads), from /proc."""
    fields = Path(f"/proc/{pid}/stat").read_text().rpartition(")")[2].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def _peak_rss_mib(pid: int) -> float | None:
    m = re.search(r"VmHWM:\s+(\d+) kB", Path(f"/proc/{pid}/status").read_text())
    return round(int(m.group(1)) / 1024, 1) if m else None


# ---- the load generator: one process, one node, many simulated workers ------------------------
class SimWorker:
    """One simulated trainer worker's state."""

    def __init__(self, name: str, first_poll: float):
        self.name = name
        self.lease: dict | None = None  # get_job's answer, as the worker's pool.Lease.payload
        self.request = None          # pending get_job future
        self.next_poll = first_poll
        self.next_beat = 0.0
        self.done_at = 0.0
        self.claimed_at = 0.0


def _generator(index: int, workers: int, args: dict, env: dict, stop, out_queue) -> None:
    os.environ.update(env)
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String, UInt8MultiArray
    from std_srvs.srv import Trigger

    from codesign_ros import weights
    from codesign_ros.evolution import REPLAY_KEYS, Job, JobResult
    from codesign_ros.leases import nonce
    from codesign_ros.nodes.common import (
        GET_JOB,
        JOB_WEIGHTS,
        LATCHED,
        PROGRESS,
        RELIABLE,
        RESULTS,
        STATUS,
    )
    from codesign_ros.policies import PolicyConfig, make_actor_critic
    from codesign_ros.pool import SETTLE_S
    from codesign_ros.ppo import evaluation_seed
    from codesign_ros.wire import WireError, check_blob, decode_json, encode_json

    rclpy.init()
    node = rclpy.create_node(f"load_generator_{index}")
    client = node.create_client(Trigger, GET_JOB)
    pub_result = node.create_publisher(UInt8MultiArray, RESULTS, RELIABLE)
    pub_progress = node.create_publisher(String, PROGRESS, RELIABLE)
    blobs: dict[str, bytes] = {}

    def on_weights(msg):
        blob = bytes(msg.data)
        try:
            meta = check_blob(blob)
        except WireError:
            return
        # by the job they were made for (their header's job_id), not only by their tensors'
        # sha256 as the worker keeps them: siblings can inherit the same tensors for other
        # bodies, and the worker then finds the other body's header ("initial weights are for
        # another body") and gives the job back
        blobs[(meta["sha256"], meta.get("job_id"))] = blob
        while len(blobs) > 4096:
            blobs.pop(next(iter(blobs)))

    # every job's weights reach every worker; this node takes them for its many workers, so it
    # keeps more of them than a worker's LATCHED depth while it is busy
    node.create_subscription(UInt8MultiArray, JOB_WEIGHTS, on_weights, QoSProfile(
        depth=1000, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST,
        durability=LATCHED.durability))
    train_s, poll_s = float(args["train_s"]), float(args["poll_s"])
    start = time.monotonic()
    sims = [SimWorker(f"g{index}w{i}", start + poll_s * i / max(workers, 1))
            for i in range(workers)]
    stats = {"get_job_calls": 0, "jobs": 0, "refused": 0, "heartbeats": 0, "results": 0,
             "released": 0, "late_max_s": 0.0, "late_sum_s": 0.0, "late_n": 0,
             "result_build_s": 0.0, "sent": [], "stopped": 0, "stopped_s": 0.0}
    measuring = {"on": False}

    def on_status(msg) -> None:
        # a job whose claimed lease another worker holds is stopped, as the worker does
        try:
            holders = json.loads(msg.data).get("holders", {})
        except (ValueError, AttributeError):
            return
        now = time.monotonic()
        for sim in sims:
            lease = sim.lease
            if lease is None or now - sim.claimed_at < SETTLE_S:
                continue
            holder = holders.get(lease["job_id"])
            if holder is not None and holder != nonce(lease["lease_token"]):
                stats["stopped"] += 1
                stats["stopped_s"] += now - sim.claimed_at
                sim.lease, sim.next_poll = None, now

    node.create_subscription(String, STATUS, on_status, LATCHED)

    def beat(sim: SimWorker, state: str) -> None:
        lease = sim.lease
        pub_progress.publish(String(data=encode_json("heartbeat", {
            "schema": "codesign_ros/heartbeat/2", "worker": sim.name, "job_id": lease["job_id"],
            "state": state, "run_id": lease["run_id"], "lease_token": lease["lease_token"],
            "update": 0, "eval_return": None})))
        stats["heartbeats"] += 1

    def on_answer(sim: SimWorker, future) -> None:
        sim.request = None
        resp = future.result()
        now = time.monotonic()
        if resp is None or not resp.success:
            stats["refused"] += 1
            sim.next_poll = now + poll_s
            return
        try:
            sim.lease = decode_json("job", resp.message)
        except WireError:
            sim.next_poll = now + poll_s
            return
        stats["jobs"] += 1
        beat(sim, "training")  # the claim, at once, as the real worker does
        sim.claimed_at, sim.next_beat, sim.done_at = now, now + 1.0, now + train_s

    def result_blob(name: str, lease: dict, blob: bytes | None) -> bytes:
        job = Job.from_json(lease, blob)
        if job.init_weights is not None:
            model = weights.from_bytes(job.init_weights)
        else:
            cfg = dict(job.policy)
            cfg["hidden"] = tuple(cfg["hidden"])
            model = make_actor_critic(job.method, job.body, job.task, PolicyConfig(**cfg),
                                      seed=job.init_seed)
        header = {"job_id": job.job_id, "robot_id": str(job.robot_id), "fitness": "0.0",
                  "eval_update": 0, "eval_seed": evaluation_seed(job.seed),
                  "action_mode": job.ppo.action_mode,
                  "episode_steps": job.ppo.episode_steps,
                  "torch_threads": job.ppo.torch_threads}
        assert set(header) >= set(REPLAY_KEYS)
        fitness = float(job.robot_id % 97) / 97  # distinct, so the GA ranks something
        res = JobResult(job.job_id, job.robot_id, fitness, 0.0, [], 0, 0, train_s,
                        weights.to_bytes(model, header), name, lease["run_id"],
                        lease["lease_token"])
        return res.to_blob(job.method)

    def tick() -> None:
        now = time.monotonic()
        for sim in sims:
            if sim.lease is not None:
                if now >= sim.next_beat:
                    late = now - sim.next_beat
                    if measuring["on"]:
                        stats["late_max_s"] = max(stats["late_max_s"], late)
                        stats["late_sum_s"] += late
                        stats["late_n"] += 1
                    beat(sim, "training")
                    sim.next_beat = max(sim.next_beat + 1.0, now + 0.5)
                if now >= sim.done_at:
                    lease = sim.lease
                    blob = None
                    if lease["init_sha256"] is not None:
                        blob = blobs.get((lease["init_sha256"], lease["job_id"]))
                        if blob is None:
                            if now - sim.claimed_at > 30.0:  # the worker's weights_timeout_s
                                beat(sim, "released")
                                stats["released"] += 1
                                sim.lease, sim.next_poll = None, now
                            continue
                    t0 = time.perf_counter()
                    msg = UInt8MultiArray()
                    msg.data = result_blob(sim.name, lease, blob)
                    pub_result.publish(msg)
                    stats["result_build_s"] += time.perf_counter() - t0
                    stats["results"] += 1
                    stats["sent"].append(lease["job_id"])
                    sim.lease, sim.next_poll = None, time.monotonic() + poll_s
            elif sim.request is None and now >= sim.next_poll:
                if not client.service_is_ready():
                    sim.next_poll = now + poll_s
                    continue
                stats["get_job_calls"] += 1
                sim.request = client.call_async(Trigger.Request())
                sim.request.add_done_callback(lambda f, s=sim: on_answer(s, f))
                sim.next_poll = now + 10.0  # an abandoned call is asked again (the worker: 10 s)

    node.create_timer(0.02, tick)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        while not stop["quit"].is_set():
            if stop["measure"].is_set() and not measuring["on"]:
                measuring["on"] = True
            executor.spin_once(timeout_sec=0.05)
    finally:
        stats["cpu_s"] = time.process_time()
        out_queue.put((index, stats))
        node.destroy_node()
        rclpy.try_shutdown()


# ---- the benchmark -----------------------------------------------------------------------------
class StatusWatch:
    """The manager's latest status, heard on codesign/status in a thread of this process."""

    def __init__(self):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from std_msgs.msg import String

        from codesign_ros.nodes.common import LATCHED, STATUS
        self.context = rclpy.context.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node("load_bench_status", context=self.context)
        self.latest: dict | None = None
        self.heard = threading.Event()
        self.node.create_subscription(String, STATUS, self._on_status, LATCHED)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.stop = False
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _on_status(self, msg) -> None:
        self.latest = json.loads(msg.data)
        self.heard.set()

    def _spin(self) -> None:
        while not self.stop:
            self.executor.spin_once(timeout_sec=0.1)

    def next(self, timeout: float = 10.0) -> dict:
        """Return the first status heard after this call."""
        self.heard.clear()
        if not self.heard.wait(timeout):
            raise RuntimeError("no status from the manager")
        return self.latest

    def close(self) -> None:
        self.stop = True
        self.thread.join(timeout=5)
        self.node.destroy_node()
        import rclpy
        rclpy.try_shutdown(context=self.context)


def _delta(a: dict, b: dict) -> dict:
    """Costs of the callbacks between statuses a and b: {kind: {n, cpu_ms, mean}}."""
    out = {}
    for kind, cb in b["costs_us"].items():
        ca = a["costs_us"].get(kind, {"n": 0, "cpu_ms": 0.0, "wall_mean": 0.0})
        n = cb["n"] - ca["n"]
        cpu_ms = cb["cpu_ms"] - ca["cpu_ms"]
        wall_ms = cb["wall_mean"] * cb["n"] / 1e3 - ca["wall_mean"] * ca["n"] / 1e3
        out[kind] = {"n": n, "cpu_ms": round(cpu_ms, 1),
                     "mean_us": round(1e3 * cpu_ms / n, 1) if n else None,
                     "wall_mean_us": round(1e3 * wall_ms / n, 1) if n else None}
    return out


# a robot of the paper's PPO budget on one core: bench_ppo's 2.5 robots per core-hour (GAT rows)
PAPER_TRAIN_S = 3600 / 2.5


def capacity(costs: dict, cpu_s: float, seconds: float, train_s: float,
             idle_us_per_s: float = 0.0) -> dict:
    """Workers at 1-s heartbeats that one core serves, from the per-message costs.

    A worker sends, per second, 1 heartbeat, and per job (every train_s seconds) a get_job, a
    claim heartbeat and a result; a generation's bookkeeping is shared by the results that fill
    it; refused get_job calls come at the rate measured per job. The 1 s timer is a fixed cost.
    Each message also costs the executor and DDS what the process spent outside the callbacks
    (less what it spends idle, ``idle_us_per_s``, a fixed cost too), shared evenly among the
    messages.
    """
    def mean(kind):
        c = costs.get(kind)
        return (c["cpu_ms"] * 1e3 / c["n"]) if c and c["n"] else 0.0
    n = {k: (costs[k]["n"] if k in costs else 0) for k in
         ("heartbeat", "get_job", "get_job_refused", "result", "generation", "timer")}
    messages = n["heartbeat"] + n["get_job"] + n["get_job_refused"] + n["result"]
    in_callbacks_ms = sum(c["cpu_ms"] for c in costs.values())
    outside_us = cpu_s * 1e6 - in_callbacks_ms * 1e3 - idle_us_per_s * seconds
    overhead_us = max(0.0, outside_us / messages) if messages else 0.0
    jobs = max(n["get_job"], 1)
    gen_per_result = (costs["generation"]["cpu_ms"] * 1e3 / n["result"]
                      if n["generation"] and n["result"] else 0.0)
    refused_per_job = n["get_job_refused"] / jobs
    hb, gj, rs, rf = mean("heartbeat"), mean("get_job"), mean("result"), mean("get_job_refused")
    timer_us_per_s = mean("timer") * (n["timer"] / seconds if seconds else 1.0)
    per_job = gj + hb + rs + gen_per_result + refused_per_job * rf + \
        overhead_us * (3 + refused_per_job)
    per_worker_s = hb + overhead_us + per_job / train_s
    fixed = timer_us_per_s + idle_us_per_s
    workers = (1e6 - fixed) / per_worker_s
    paper = (1e6 - fixed) / (hb + overhead_us + per_job / PAPER_TRAIN_S)
    beats_only = (1e6 - fixed) / (hb + overhead_us)
    formula = (f"W = (1e6 - timer {timer_us_per_s:.0f} - idle {idle_us_per_s:.0f} us/s) / "
               f"(heartbeat {hb:.1f} + overhead "
               f"{overhead_us:.1f} + (get_job {gj:.1f} + claim {hb:.1f} + result {rs:.1f} + "
               f"generation/result {gen_per_result:.1f} + {refused_per_job:.2f} x (refused "
               f"{rf:.1f}) + {3 + refused_per_job:.2f} x overhead {overhead_us:.1f}) / "
               f"train_s {train_s:g}) = {workers:.0f}")
    return {"workers_per_core": round(workers), "workers_per_core_heartbeats_only":
            round(beats_only), "workers_per_core_paper_jobs": round(paper),
            "cpu_us_per_job": round(per_job, 1), "overhead_us_per_message": round(overhead_us, 1),
            "us_per_worker_second": round(per_worker_s, 1), "formula": formula}


def run(workers: int, population: int, args, tmp: Path, domain: int) -> dict:
    from _system import Nodes
    nodes = Nodes(tmp / f"logs-{workers}", domain)
    if args.manager_src:
        nodes.env["PYTHONPATH"] = str(Path(args.manager_src).resolve())
    out = tmp / f"run-{workers}"
    env = {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "ROS_DOMAIN_ID": str(domain)}
    os.environ.update(env)
    ctx = mp.get_context("spawn")
    stop = {"quit": ctx.Event(), "measure": ctx.Event()}
    queue = ctx.Queue()
    procs, watch = [], None
    try:
        manager = nodes.start("manager", "evolution_manager", f"config:={CONFIG}",
                              f"output_dir:={out}", f"population_size:={population}",
                              "robots:=1000000", f"lease_timeout_s:={args.lease_s}",
                              "rerun:=off", "exit_when_done:=false")
        nodes.wait_log("manager", "waiting for trainer workers", timeout=180)
        watch = StatusWatch()
        watch.next(timeout=30)
        # what the manager spends with no worker at all (DDS's own threads, the timer, the
        # executor's wake-ups): left out of the per-message overhead
        idle0, i0 = _proc_cpu_s(manager.pid), time.monotonic()
        time.sleep(args.idle_s)
        idle_us_per_s = 1e6 * (_proc_cpu_s(manager.pid) - idle0) / (time.monotonic() - i0)
        share = [workers // args.procs + (i < workers % args.procs) for i in range(args.procs)]
        gen_args = {"train_s": args.train_s, "poll_s": args.poll_s}
        for i, n in enumerate(share):
            p = ctx.Process(target=_generator, args=(i, n, gen_args, env, stop, queue),
                            daemon=True)
            p.start()
            procs.append(p)
        time.sleep(args.warmup)
        # Warm-up also lasts until the manager has accepted a robot: on a loaded machine the
        # generators can take longer than --warmup to start, and the window must be steady.
        deadline = time.monotonic() + 120.0
        while watch.next()["robots_trained"] == 0:
            if time.monotonic() > deadline:
                raise RuntimeError("the manager accepted no robot in 120 s of warm-up")
        stop["measure"].set()
        first = watch.next()
        cpu0, t0 = _proc_cpu_s(manager.pid), time.monotonic()
        time.sleep(args.seconds)
        last = watch.next()
        cpu1, t1 = _proc_cpu_s(manager.pid), time.monotonic()
        peak = _peak_rss_mib(manager.pid)
        stop["quit"].set()
        gens = dict(queue.get(timeout=60) for _ in procs)
        for p in procs:
            p.join(timeout=30)
        time.sleep(args.drain_s)  # the manager takes what the generators sent last
    finally:
        stop["quit"].set()
        for p in procs:
            if p.is_alive():
                p.kill()
        if watch is not None:
            watch.close()
        nodes.stop()
    final = json.loads((out / "status.json").read_text())
    elapsed = t1 - t0
    costs = _delta(first, last)
    cpu_status = last["cpu_s"] - first["cpu_s"]
    late_n = sum(g["late_n"] for g in gens.values())
    sent = [j for g in gens.values() for j in g["sent"]]
    robots = sorted(int(p.stem) for p in (out / "robots").glob("*.json"))
    dups = lambda s: s["dropped"].get("duplicate result", 0)  # noqa: E731
    return {
        "workers": workers, "population": population, "generator_processes": args.procs,
        "train_s": args.train_s, "lease_s": args.lease_s, "seconds": round(elapsed, 1),
        "robots_per_minute": round(60 * (last["robots_trained"] - first["robots_trained"])
                                   / elapsed, 1),
        "generations": last["generation"] - first["generation"],
        "leases_expired": last["leases"]["expired"] - first["leases"]["expired"],
        "duplicates_ignored": dups(last) - dups(first),
        # jobs a simulated worker stopped because another held their lease, and the seconds
        # of training they had had (the whole run)
        "stopped_jobs": sum(g["stopped"] for g in gens.values()),
        "stopped_s": round(sum(g["stopped_s"] for g in gens.values()), 1),
        "dropped": {k: v - first["dropped"].get(k, 0) for k, v in last["dropped"].items()
                    if v - first["dropped"].get(k, 0)},
        "manager_cpu_pct_of_core": round(100 * (cpu1 - cpu0) / elapsed, 1),
        "manager_peak_rss_mib": peak,
        "generator_heartbeat_late_max_s": round(max(g["late_max_s"] for g in gens.values()), 3),
        "generator_heartbeat_late_mean_s": round(sum(g["late_sum_s"] for g in gens.values())
                                                 / max(late_n, 1), 3),
        "generator_cpu_s": round(sum(g["cpu_s"] for g in gens.values()), 1),
        "costs": costs,
        "manager_idle_cpu_pct_of_core": round(idle_us_per_s / 1e4, 2),
        "capacity": capacity(costs, cpu_status, elapsed, args.train_s, idle_us_per_s),
        # the whole run's accounting (start to close), for the test of this benchmark
        "accounting": {"results_sent": len(sent), "distinct_jobs_sent": len(set(sent)),
                       "robots_trained": final["robots_trained"], "robot_files": len(robots),
                       "distinct_robot_files": len(set(robots)),
                       "duplicates": dups(final), "dropped": final["dropped"],
                       "results_handled": final["costs_us"].get("result", {}).get("n", 0)},
    }


def report(r: dict) -> str:
    c = r["costs"]
    lines = [f"{r['workers']} workers, population {r['population']} ({r['generator_processes']} "
             f"generator processes, training {r['train_s']:g} s, leases {r['lease_s']:g} s, "
             f"{r['seconds']:.0f} s measured):",
             f"  robots accepted per minute {r['robots_per_minute']:.0f}, generations "
             f"{r['generations']}, leases expired {r['leases_expired']}, duplicate results "
             f"ignored {r['duplicates_ignored']}, jobs stopped for another holder "
             f"{r['stopped_jobs']} ({r['stopped_s']:.0f} s of training), other drops "
             f"{r['dropped'] or 'none'}",
             f"  manager CPU {r['manager_cpu_pct_of_core']:.1f}% of a core, peak RSS "
             f"{r['manager_peak_rss_mib']} MiB; generators' heartbeats late by up to "
             f"{r['generator_heartbeat_late_max_s']:.2f} s (mean "
             f"{r['generator_heartbeat_late_mean_s']:.3f} s)",
             "  manager CPU per message (us): " + ", ".join(
                 f"{k} {v['mean_us']} (n {v['n']}, wall {v['wall_mean_us']})"
                 for k, v in c.items() if v["n"]),
             f"  outside the callbacks (executor, DDS): "
             f"{r['capacity']['overhead_us_per_message']} us per message",
             f"  capacity: {r['capacity']['formula']}",
             f"  (jobs of the paper's PPO budget, {PAPER_TRAIN_S:.0f} s each: "
             f"{r['capacity']['workers_per_core_paper_jobs']} workers; heartbeats alone: "
             f"{r['capacity']['workers_per_core_heartbeats_only']} workers)"]
    return "\n".join(lines)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", default="100,300", help="simulated workers, one run each")
    ap.add_argument("--population", default="100,600", help="population of each run")
    ap.add_argument("--seconds", type=float, default=120.0, help="measured seconds per run")
    ap.add_argument("--warmup", type=float, default=20.0, help="seconds before measuring")
    ap.add_argument("--train-s", type=float, default=10.0, help="a simulated job's training")
    ap.add_argument("--idle-s", type=float, default=5.0,
                    help="seconds the manager's idle CPU is measured, before any worker")
    ap.add_argument("--drain-s", type=float, default=2.0,
                    help="seconds between the generators' end and the manager's")
    ap.add_argument("--poll-s", type=float, default=0.5, help="an idle worker's get_job period")
    ap.add_argument("--lease-s", type=float, default=10.0, help="the manager's lease timeout")
    ap.add_argument("--procs", type=int, default=4, help="load-generator processes")
    ap.add_argument("--domain", type=int, default=77, help="ROS domain of the benchmark")
    ap.add_argument("--manager-src", default="", help="run the manager from this source tree")
    ap.add_argument("--out", default="", help="write the figures here as JSON")
    ap.add_argument("--tmp", default="", help="folder for the runs and logs (default: temp)")
    args = ap.parse_args(argv)
    from codesign_ros.nodes.common import use_node_transports
    use_node_transports()  # this process and its load generators (spawned), as the nodes
    sizes = list(zip((int(w) for w in args.workers.split(",")),
                     (int(p) for p in args.population.split(","))))
    tmp = Path(args.tmp or tempfile.mkdtemp(prefix="bench_manager_load_"))
    tmp.mkdir(parents=True, exist_ok=True)
    results = {"cores": len(os.sched_getaffinity(0)),
               "load_average": os.getloadavg(), "manager_src": args.manager_src or str(ROOT),
               "runs": []}
    for workers, population in sizes:
        r = run(workers, population, args, tmp, args.domain)
        results["runs"].append(r)
        print(report(r), flush=True)
    if args.out:
        Path(args.out).write_text(json.dumps(results, indent=1) + "\n")
    return results


if __name__ == "__main__":
    main()
