"""evolution_manager: owns the population and the GA; leases training jobs to trainer workers.

    ros2 run codesign_ros evolution_manager --ros-args -p task:=Thrower-v0 -p method:=gat-local \
        -p config:=/path/quick.yaml -p output_dir:=runs/ros

Workers call codesign/get_job (std_srvs/Trigger; the answer's message is a job JSON), read the
inherited weights from codesign/job_weights, send heartbeats on codesign/progress and the
trained weights on codesign/results. Restarted on the same output_dir, the manager resumes.

The manager counts the CPU time (``time.thread_time_ns``) and wall time of its callbacks by kind
(get_job, heartbeat, result, a generation's bookkeeping, the 1 s timer): the status message's
``costs_us`` (and status.json at close) say how many of each it handled and what one cost on
average; bench/bench_manager_load.py turns them into the number of workers one core serves.

Every job carries the run's id and a fresh lease token (leases.py); heartbeats and results must
carry both, and the manager drops, with the reason in its log, any that belong to another run
or to a node that never held the lease: two runs on one domain do not mix. Names are relative,
so ``--ros-args -r __ns:=/exp1`` moves a whole system into its own namespace.
"""
from __future__ import annotations

import json
import time
from collections import Counter
from time import perf_counter_ns, thread_time_ns

from rclpy.node import Node
from std_msgs.msg import String, UInt8MultiArray
from std_srvs.srv import Trigger

from ..config import ConfigError, load_config
from ..evolution import CoDesign, Job, JobResult, Robot
from ..fsutil import atomic_write_json
from ..leases import LeaseBook
from ..policies import METHODS
from ..viz import RunViz, parse_mode
from ..wire import DEFAULT_MAX_BLOB, WireError, decode_json, encode_json
from .common import (
    BEST,
    BEST_ROBOT,
    GENERATIONS,
    GET_JOB,
    INBOX,
    JOB_WEIGHTS,
    LATCHED,
    LATEST,
    NEWBORNS,
    POPULATION,
    PROGRESS,
    RESULTS,
    STATUS,
    ParameterError,
    declare,
    node_main,
)

PARAMETERS = {
    "task": ("Thrower-v0", "EvoGym task id"),
    "method": ("gat-local", " | ".join(METHODS)),
    "config": ("", "YAML run configuration (config/*.yaml); empty: the defaults"),
    "seed": (0, "run seed"),
    "output_dir": ("runs/ros", "run folder; an existing run there resumes"),
    "population_size": (0, "robots per generation; 0: from the config"),
    "robots": (0, "budget, robots trained; 0: from the config"),
    "lease_timeout_s": (120.0, "seconds a job stays leased without a heartbeat"),
    "claim_timeout_s": (5.0, "seconds a job handed out is held for its worker's first "
                             "heartbeat (its claim) before it goes out again"),
    "max_blob_bytes": (DEFAULT_MAX_BLOB, "largest weight blob accepted"),
    "exit_when_done": (True, "stop the node when the run has finished"),
    "rerun": ("save", "Rerun view of the generations: save (output_dir/run.rrd), spawn (a "
                      "viewer too), connect or a viewer URL (rerun+http://host:9876/proxy; "
                      "streams there too), off"),
}


class CallbackCosts:
    """CPU time (this thread's) and wall time of the manager's callbacks, summed by kind.

    About 1 us a callback (two clock reads of each kind), so it is always on.
    """

    def __init__(self):
        self.sums: dict[str, list[int]] = {}  # kind -> [n, cpu ns, wall ns]

    @staticmethod
    def start() -> tuple[int, int]:
        return thread_time_ns(), perf_counter_ns()

    def add(self, kind: str, started: tuple[int, int],
            less: tuple[int, int] = (0, 0)) -> tuple[int, int]:
        """Count one ``kind`` callback begun at ``started``, less ``less`` (cpu, wall ns) of it.

        Returns its (cpu, wall) ns.
        """
        cpu = thread_time_ns() - started[0] - less[0]
        wall = perf_counter_ns() - started[1] - less[1]
        sums = self.sums.get(kind)
        if sums is None:
            sums = self.sums[kind] = [0, 0, 0]
        sums[0] += 1
        sums[1] += cpu
        sums[2] += wall
        return cpu, wall

    def summary(self) -> dict:
        """{kind: {n, mean (CPU us), wall_mean (us), cpu_ms (total)}}."""
        return {kind: {"n": n, "mean": round(cpu / n / 1e3, 1),
                       "wall_mean": round(wall / n / 1e3, 1), "cpu_ms": round(cpu / 1e6, 1)}
                for kind, (n, cpu, wall) in sorted(self.sums.items())}


class EvolutionManager(Node):
    def __init__(self):
        super().__init__("evolution_manager")
        p = declare(self, PARAMETERS)
        for name in ("lease_timeout_s", "claim_timeout_s"):
            if not p[name] > 0:
                raise ParameterError(f"parameter {name} must be > 0, got {p[name]!r}")
        self.finished, self.exit_code = False, 0
        self.broken = False   # a write to the run folder failed: stop, and write nothing more
        self.dropped: Counter[str] = Counter()   # messages not taken, by reason (in the status)
        self.lease_events: Counter[str] = Counter()  # leases expired / given back (in the status)
        self.costs = CallbackCosts()
        self._generation_ns = (0, 0)   # (cpu, wall) of the generations finished in a callback
        self.max_blob = int(p["max_blob_bytes"])
        self.exit_when_done = bool(p["exit_when_done"])
        cfg = load_config(p["config"] or None, task=p["task"], method=p["method"],
                          seed=int(p["seed"]),
                          population_size=int(p["population_size"]) or None,
                          robots=int(p["robots"]) or None)
        try:
            rerun_mode, rerun_url = parse_mode(p["rerun"])
        except ValueError as exc:
            raise ConfigError(str(exc)) from exc
        self.run = CoDesign.open(cfg, p["output_dir"])
        self.viz = RunViz(p["output_dir"], rerun_mode, rerun_url)
        for report in self.run.reports:  # a resumed run's file is written again from the start
            self.viz.log_generation(report, cfg.task, cfg.method)
        recovered = self.run.recover_saved()
        if self.run.resumed:
            self.get_logger().info(f"resumed {p['output_dir']}: generation {self.run.generation}, "
                                   f"{self.run.robots_trained} robots trained ({recovered} "
                                   "recovered from result files)")
        self.key = self.run.key
        self.book = LeaseBook(float(p["lease_timeout_s"]), key=self.key,
                              claim_timeout=float(p["claim_timeout_s"]))
        self.jobs: dict[str, Job] = {}   # job_id -> the job, made once
        self.newborns: dict[str, Robot] = {}  # job_id -> the robot, of the current generation
        self.population_changed = False  # a robot trained since the population was published
        self.last_lease = time.monotonic()
        # another manager in this namespace (a second publisher of the status): its answers to
        # get_job calls take some of ours, and unclaimed leases go out again (leases.py)
        self.shared_namespace = False
        self.pub_weights = self.create_publisher(UInt8MultiArray, JOB_WEIGHTS, LATCHED)
        self.pub_gen = self.create_publisher(String, GENERATIONS, LATCHED)
        self.pub_status = self.create_publisher(String, STATUS, LATCHED)
        self.pub_best = self.create_publisher(UInt8MultiArray, BEST_ROBOT, LATEST)
        self.pub_best_json = self.create_publisher(String, BEST, LATEST)
        self.pub_population = self.create_publisher(String, POPULATION, LATEST)
        self.pub_newborns = self.create_publisher(String, NEWBORNS, LATCHED)
        self.announced: set[int] = set()  # newborns published
        self.create_service(Trigger, GET_JOB, self.on_get_job, qos_profile=INBOX)
        self.create_subscription(UInt8MultiArray, RESULTS, self.on_result, INBOX)
        self.create_subscription(String, PROGRESS, self.on_progress, INBOX)
        self.create_timer(1.0, self.on_timer)
        for report in self.run.reports:
            self.pub_gen.publish(String(data=json.dumps(report, sort_keys=True)))
        self._advance()
        self.get_logger().info(f"co-design {cfg.task} / {cfg.method}, seed {cfg.seed}, run "
                               f"{self.key.run_id}: {cfg.budget} robots, waiting for trainer "
                               "workers")

    # ---- the run -----------------------------------------------------------------------------
    def _advance(self, queue: bool = True) -> None:
        """Finish generations whose robots are all trained; queue the newborns.

        ``queue`` False: only if a generation finished (a result came in; else the queue and
        the population have not changed, and the timer publishes the population's fitness).
        What finishing them costs (CPU and wall) is counted as ``generation``, and kept in
        ``_generation_ns`` so that the result that completed them is counted without it.
        """
        started = self.costs.start()
        finished = False
        while not self.run.finished and self.run.generation_complete():
            self._finish_generation()
            finished = True
        if finished or queue:
            self._queue_newborns()
        if finished:
            cpu, wall = self.costs.add("generation", started)
            self._generation_ns = (self._generation_ns[0] + cpu, self._generation_ns[1] + wall)

    def _finish_generation(self) -> None:
        report = self.run.finish_generation()
        self.pub_gen.publish(String(data=json.dumps(report, sort_keys=True)))
        self.viz.log_generation(report, self.run.config.task, self.run.config.method)
        self._publish_best(report)
        self.get_logger().info(
            f"generation {report['generation']}: best {report['best_fitness']:.3f} mean "
            f"{report['mean_fitness']:.3f} ({report['robots_trained']}/"
            f"{self.run.config.budget} robots)")

    def _queue_newborns(self) -> None:
        self.newborns = {robot.job_id: robot for robot in self.run.newborns()}
        for robot in self.newborns.values():
            self.book.add(robot.job_id)
            if robot.id not in self.announced:
                self.announced.add(robot.id)
                self.pub_newborns.publish(String(data=encode_json("newborn", {
                    "schema": "codesign_ros/newborn/1", "robot_id": robot.id,
                    "parent": robot.parent, "body": robot.body, "generation": robot.generation,
                    "job_id": robot.job_id,
                    "inherits": robot.parent is not None and self.run.config.method != "mlp"})))
        self._publish_population()
        if self.run.finished:
            self.get_logger().info(f"run finished: {self.run.robots_trained} robots trained")
            try:  # the best robot's rollout, with attention for a GAT, ends the Rerun view
                self.viz.log_best_rollout()
            except Exception as exc:  # noqa: BLE001 - a view must never cost the run
                self.get_logger().error(f"rerun: cannot log the best robot's rollout: {exc}")
            self._publish_status()
            if self.exit_when_done:
                self.finished = True

    def _job(self, job_id: str) -> Job:
        if job_id not in self.jobs:
            self.jobs[job_id] = self.run.make_job(self.newborns[job_id])
        return self.jobs[job_id]

    def _publish_population(self) -> None:
        self.population_changed = False
        run = self.run
        robots = [run.robots[i] for i in run.population]
        self.pub_population.publish(String(data=encode_json("population", {
            "schema": "codesign_ros/population/1", "task": run.config.task,
            "method": run.config.method, "generation": run.generation,
            "robots_trained": run.robots_trained, "budget": run.config.budget,
            "finished": run.finished,
            "robots": [{"id": r.id, "parent": r.parent, "body": r.body, "born": r.generation,
                        "fitness": r.fitness, "initial_return": r.initial_return}
                       for r in robots]})))

    def _publish_best(self, report: dict) -> None:
        best = json.loads((self.run.out / "best.json").read_text())
        self.pub_best_json.publish(String(data=encode_json("best", {
            "schema": "codesign_ros/best/1", "robot_id": best["id"], "body": best["body"],
            "fitness": best["fitness"], "generation": best["generation"],
            "parent": best["parent"], "task": best["task"], "method": best["method"],
            "seed": best["seed"]})))
        try:
            blob = self.run.robot_blob(report["best_robot"], report["generation"])
        except (OSError, ValueError) as exc:
            self.get_logger().error(f"cannot publish the best robot: {exc}")
            return
        msg = UInt8MultiArray()
        msg.data = blob
        self.pub_best.publish(msg)

    # ---- callbacks ---------------------------------------------------------------------------
    def on_get_job(self, request, response):
        started = self.costs.start()
        try:
            return self._on_get_job(response)
        finally:
            self.costs.add("get_job" if response.success else "get_job_refused", started)

    def _on_get_job(self, response):
        self._expire()
        lease = self.book.lease(reoffer=self.shared_namespace)
        if lease is None:
            response.success = False
            response.message = ("run finished" if self.run.finished else
                                "no job free: all robots of this generation are leased")
            return response
        try:
            job = self._job(lease.job_id)
            text = encode_json("job", job.to_json(self.book.timeout, self.key.run_id,
                                                  lease.token))
        except Exception as exc:  # noqa: BLE001 - e.g. a parent's weight file gone bad
            # to the queue's back: the other jobs go on while this one cannot be made
            self.book.release(lease.job_id, lease.token, front=False)
            self.get_logger().error(f"cannot prepare job {lease.job_id}: {exc!r}")
            response.success, response.message = False, f"job {lease.job_id} not ready: {exc}"
            return response
        if job.init_weights is not None:
            msg = UInt8MultiArray()
            msg.data = job.init_weights
            self.pub_weights.publish(msg)
        self.last_lease = time.monotonic()
        self.get_logger().info(f"leased job {lease.job_id} (attempt {lease.attempts})")
        response.success, response.message = True, text
        return response

    def on_progress(self, msg: String) -> None:
        started = self.costs.start()
        try:
            self._on_progress(msg)
        finally:
            self.costs.add("heartbeat", started)

    def _on_progress(self, msg: String) -> None:
        try:
            beat = decode_json("heartbeat", msg.data)
        except WireError as exc:
            self.get_logger().error(f"dropped a progress message: {exc}")
            self.dropped["malformed heartbeat"] += 1
            return
        if beat["run_id"] != self.key.run_id:  # another run's worker on this domain
            self.get_logger().warning(
                f"dropped heartbeats of another run ({beat['run_id']}, worker "
                f"{beat['worker']}): this run is {self.key.run_id}", throttle_duration_sec=60)
            self.dropped["heartbeat of another run"] += 1
            return
        job_id, token = beat["job_id"], beat["lease_token"]
        if beat["state"] == "released":
            if self.book.release(job_id, token):
                self.lease_events["released"] += 1
                self.get_logger().info(f"{beat['worker']} gave job {job_id} back")
            return
        if not self.book.heartbeat(job_id, token, beat["worker"]) and \
                job_id not in self.book.done:
            self.get_logger().warning(
                f"dropped a heartbeat for job {job_id} from {beat['worker']}: it does not hold "
                "the job's lease", throttle_duration_sec=30)
            self.dropped["heartbeat without the lease"] += 1

    def on_result(self, msg: UInt8MultiArray) -> None:
        started, self._generation_ns = self.costs.start(), (0, 0)
        try:
            self._on_result(msg)
        finally:  # the generations it finished are counted apart
            self.costs.add("result", started, self._generation_ns)

    def _on_result(self, msg: UInt8MultiArray) -> None:
        try:
            result = JobResult.from_blob(bytes(msg.data), self.max_blob)
        except WireError as exc:
            self.get_logger().error(f"dropped a result: {exc}")
            self.dropped["malformed result"] += 1
            return
        if result.run_id != self.key.run_id:
            self.get_logger().warning(
                f"dropped a result for job {result.job_id} from {result.worker}: it belongs to "
                f"another run ({result.run_id}; this run is {self.key.run_id})")
            self.dropped["result of another run"] += 1
            return
        if not self.book.key.verify(result.job_id, result.lease_token):
            self.get_logger().warning(
                f"dropped a result for job {result.job_id} from {result.worker}: its sender "
                "never held a lease of this job")
            self.dropped["result without a lease"] += 1
            return
        try:
            stored = self.run.record(result)
        except OSError as exc:
            self._stop_on_write_error(exc)
            return
        except ValueError as exc:
            # not stored: the lease stays, expires, and the robot is trained again
            self.get_logger().error(f"cannot store the result of job {result.job_id}: {exc}")
            return
        if not stored:
            kind = "duplicate" if result.job_id in self.book.done else "unknown"
            self.get_logger().warning(f"ignored a {kind} result for job {result.job_id}")
            self.dropped[f"{kind} result"] += 1
            return
        self.book.complete(result.job_id, result.lease_token)
        self.get_logger().info(f"robot {result.robot_id} trained by {result.worker}: fitness "
                               f"{result.fitness:.3f} ({self.run.robots_trained}/"
                               f"{self.run.config.budget})")
        self.jobs.pop(result.job_id, None)
        self.newborns.pop(result.job_id, None)
        self.population_changed = True
        try:
            self._advance(queue=False)
        except OSError as exc:
            self._stop_on_write_error(exc)

    def _stop_on_write_error(self, exc: OSError) -> None:
        """Say in one line that the run folder is unwritable (a full disk), and stop: exit 1.

        Every file of the run is written atomically, so the folder still holds the last
        consistent state; what is in memory may not be, so nothing more is written.
        """
        self.get_logger().error(
            f"cannot write the run folder {self.run.out}: {exc}; stopping. Start the manager "
            "again once the folder is writable: the run resumes")
        self.broken, self.finished, self.exit_code = True, True, 1

    def _expire(self) -> None:
        for lease in self.book.expire():
            self.lease_events["expired"] += 1
            who = f"worker {lease.worker}" if lease.claimed else "never claimed"
            self.get_logger().warning(f"lease of job {lease.job_id} expired ({who}); back in "
                                      "the queue")

    def on_timer(self) -> None:
        started = self.costs.start()
        try:
            self._expire()
            self.shared_namespace = self.count_publishers(STATUS) > 1
            if self.population_changed:  # at most once a second: it is the whole population
                self._publish_population()
            self._publish_status()
        finally:
            self.costs.add("timer", started)

    def _publish_status(self) -> None:
        status = self._status()
        if status["waiting_for_workers"] and status["idle_s"] >= 30 and \
                int(status["idle_s"]) % 30 == 0:
            self.get_logger().warning(f"waiting for workers: no trainer worker has taken a job "
                                      f"for {status['idle_s']:.0f} s ({len(status['queued'])} "
                                      "queued)")
        self.pub_status.publish(String(data=json.dumps(status, sort_keys=True)))

    def _status(self) -> dict:
        """Return this manager's state and counts (the status message, and status.json)."""
        waiting = bool(self.book.queue) and not self.book.leases
        idle = time.monotonic() - self.last_lease
        state = ("finished" if self.run.finished else
                 "waiting for workers" if waiting else "training")
        return {
            "state": state,
            "generation": self.run.generation, "robots_trained": self.run.robots_trained,
            "budget": self.run.config.budget, "finished": self.run.finished,
            "queued": list(self.book.queue), "leased": sorted(self.book.leases),
            # who holds each claimed lease (its token's nonce): a worker that is not the holder
            # of the job it trains stops (leases.py)
            "holders": self.book.holders(),
            "waiting_for_workers": waiting, "run_id": self.key.run_id,
            "dropped": dict(sorted(self.dropped.items())),
            "leases": {"expired": self.lease_events["expired"],
                       "released": self.lease_events["released"]},
            "resumed": self.run.resumed,
            "idle_s": round(idle, 1) if waiting else 0.0,
            # what its callbacks cost (CPU and wall us each, by kind) and the process's CPU
            # time, for bench/bench_manager_load.py
            "costs_us": self.costs.summary(), "cpu_s": round(time.process_time(), 3),
        }

    def close(self) -> None:
        if not self.broken:
            try:
                self.run.save()
                # what this manager saw, for whoever looks afterwards (the topic is gone then)
                atomic_write_json(self.run.out / "status.json", self._status())
            except OSError as exc:
                self.get_logger().error(f"cannot save the run folder {self.run.out}: {exc}")
        self.viz.close()


def main(args=None):
    # an unwritable or full output_dir at start is one line too (exit 2), like a bad parameter
    node_main(EvolutionManager, "evolution_manager", (ConfigError, OSError), args)


if __name__ == "__main__":
    main()
