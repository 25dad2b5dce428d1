"""trainer_worker: pulls a job when idle, trains the robot with PPO, returns the weights.

    ros2 run codesign_ros trainer_worker [--ros-args -p worker_name:=gpu-box-1]
    ros2 run codesign_ros trainer_worker --ros-args -p simulator_bridges:=sim1,sim2
    ros2 run codesign_ros trainer_worker --ros-args -p runs:=/exp1,/exp2   # one pool, many runs
    ros2 run codesign_ros trainer_worker --ros-args -p runs:=auto          # every run found

Any number of workers, started and stopped at any time. Training runs in a thread so the node
keeps answering (heartbeats every second); SIGINT/SIGTERM give the current lease back. The
simulator runs in this process unless ``simulator_bridges`` names bridges (round robin per job).

Without ``runs`` a worker serves the run(s) of its own namespace (relative names). With
``runs`` it serves the runs in those namespaces (``auto``: every manager it finds on the
domain, looked for every 2 s): when idle it asks the run with the most queued jobs first (in
that run's latest status; ties go round robin after the run served last), and the next one at
once if the first has no job. A worker holds one job at a time: its heartbeats and its result
go to the namespace the job came from, with that job's run id and lease token, and its log
names the run. At shutdown it says how busy it was (and writes it to ``stats_file``).
"""
from __future__ import annotations

import json
import os
import socket
import threading
import time
from collections import Counter

from rclpy.node import Node
from rclpy.validate_namespace import validate_namespace
from std_msgs.msg import String, UInt8MultiArray
from std_srvs.srv import Trigger

from ..evolution import Job, train_job
from ..fsutil import atomic_write_json
from ..ppo import TrainingCancelled
from ..wire import DEFAULT_MAX_BLOB, WireError, check_blob, decode_json, encode_json
from .common import (
    GET_JOB,
    JOB_WEIGHTS,
    LATCHED,
    PROGRESS,
    RELIABLE,
    RESULTS,
    STATUS,
    ParameterError,
    declare,
    node_main,
)
from .sim_client import BridgeClient, RemoteEnvs

PARAMETERS = {
    "worker_name": ("", "name in heartbeats and logs; empty: host-pid"),
    "poll_period_s": (0.5, "how often an idle worker asks for a job"),
    "weights_timeout_s": (30.0, "how long to wait for a job's inherited weights"),
    "max_blob_bytes": (DEFAULT_MAX_BLOB, "largest weight blob accepted"),
    "simulator_bridges": ("", "comma-separated simulator_bridge names to simulate in; "
                              "empty: in this process"),
    "bridge_timeout_s": (30.0, "how long to wait for a simulator bridge's answer"),
    "retry_after_failure_s": (5.0, "pause before asking for a job after one failed"),
    "runs": ("", "comma-separated namespaces of the runs to serve (/exp1,/exp2), auto: every "
                 "run on the domain; empty: this node's namespace"),
    "stats_file": ("", "JSON file written at shutdown: jobs served, busy and alive seconds; "
                       "empty: none"),
}
AUTO = "auto"
DISCOVERY_PERIOD_S = 2.0
STATUS_FRESH_S = 5.0   # a status older than this (its manager gone?) counts no queued jobs
REQUEST_TIMEOUT_S = 10.0


def parse_runs(text: str) -> list[str] | None:
    """Return the namespaces of ``runs`` (None: auto, []: this node's own namespace).

    ParameterError (one line) for anything that is not a list of absolute namespaces.
    """
    text = text.strip()
    if text == AUTO:
        return None
    names: list[str] = []
    for ns in (part.strip() for part in text.split(",")):
        if not ns:
            if text:
                raise ParameterError(f"parameter runs: an empty namespace in {text!r}; give "
                                     "runs:=/exp1,/exp2, runs:=auto or nothing")
            continue
        try:
            validate_namespace(ns)
        except Exception as exc:  # noqa: BLE001 - rclpy's InvalidNamespaceException, one line
            why = str(exc).splitlines()[0].removeprefix("Invalid namespace: ").rstrip(":")
            raise ParameterError(f"parameter runs: {ns!r} is not a namespace ({why}); give "
                                 "runs:=/exp1,/exp2, runs:=auto or nothing") from None
        if ns not in names:
            names.append(ns)
    return names


class _Run:
    """One namespace the worker serves: its manager's job service, topics and latest status."""

    def __init__(self, node: TrainerWorker, ns: str | None):
        self.ns = ns  # None: the node's own namespace, relative names (the default)
        self.label = ns if ns is not None else node.get_namespace()
        name = (lambda leaf: leaf) if ns is None else (lambda leaf: f"{ns.rstrip('/')}/{leaf}")
        self.client = node.create_client(Trigger, name(GET_JOB))
        self.pub_result = node.create_publisher(UInt8MultiArray, name(RESULTS), RELIABLE)
        self.pub_progress = node.create_publisher(String, name(PROGRESS), RELIABLE)
        node.create_subscription(UInt8MultiArray, name(JOB_WEIGHTS), node.on_weights, LATCHED)
        node.create_subscription(String, name(STATUS), self.on_status, LATCHED)
        self.logger = node.get_logger()
        self.statuses: dict[str, list] = {}  # run id -> [heard at, queued jobs, finished]

    def on_status(self, msg: String) -> None:
        try:
            status = json.loads(msg.data)
            run_id, queued, finished = status["run_id"], status["queued"], status["finished"]
            if not (isinstance(run_id, str) and isinstance(queued, list)
                    and isinstance(finished, bool)):
                raise TypeError("run_id, queued or finished of the wrong type")
        except (ValueError, KeyError, TypeError) as exc:
            self.logger.error(f"dropped a status message of {self.label}: {exc!r}",
                              throttle_duration_sec=30)
            return
        if run_id not in self.statuses:
            self.logger.info(f"run {run_id} in {self.label}: {len(queued)} jobs queued")
        self.statuses[run_id] = [time.monotonic(), len(queued), finished]

    def heard(self) -> bool:
        return bool(self.statuses)

    def queued(self) -> int:
        now = time.monotonic()
        return sum(q for t, q, finished in self.statuses.values()
                   if not finished and now - t < STATUS_FRESH_S)

    def claimed(self, run_id: str) -> None:
        """One job of ``run_id`` leased to this worker: one fewer queued until the next status."""
        entry = self.statuses.get(run_id)
        if entry is not None:
            entry[1] = max(0, entry[1] - 1)


class TrainerWorker(Node):
    def __init__(self):
        super().__init__("trainer_worker")
        self.started = time.monotonic()
        p = declare(self, PARAMETERS)
        self.finished, self.exit_code = False, 0
        self.name = p["worker_name"] or f"{socket.gethostname()}-{os.getpid()}"
        self.max_blob = int(p["max_blob_bytes"])
        self.weights_timeout = float(p["weights_timeout_s"])
        self.stats_file = str(p["stats_file"])
        wanted = parse_runs(str(p["runs"]))
        self.pool = wanted != []  # serving named or discovered runs, not just its own namespace
        self.blobs: dict[tuple[str, str | None], bytes] = {}  # (sha256, job id) -> blob
        self.runs: list[_Run] = [] if self.pool else [_Run(self, None)]
        self.request = None                    # pending get_job future
        self.request_run: _Run | None = None   # the run it was sent to
        self.request_since = 0.0
        self.round: list[_Run] = []            # runs still to ask in this poll round
        self.last_served: _Run | None = None
        # the job (its payload, waiting for weights or training) and the run it came from; the
        # training thread clears self.job, and only the executor's thread sets both
        self.job: dict | None = None
        self.job_run: _Run | None = None
        self.job_since = 0.0
        self.thread: threading.Thread | None = None
        self.stopping = threading.Event()
        self.progress = {"update": 0, "eval_return": None}
        self.retry_after = float(p["retry_after_failure_s"])
        self.failed_at = -1e9
        # busy = from claiming a job to sending its result or giving it back
        self.lock = threading.Lock()
        self.busy_since: float | None = None
        self.busy_wall = 0.0
        self.jobs: list[dict] = []             # per job: run, ids, start, end, outcome
        bridges = [b.strip() for b in str(p["simulator_bridges"]).split(",") if b.strip()]
        self.bridges = None
        if bridges:
            self.bridges = BridgeClient(f"{self.get_name()}_sim", bridges,
                                        float(p["bridge_timeout_s"]), self.max_blob,
                                        self.stopping.is_set, self.get_namespace())
        if wanted:
            self.runs = [_Run(self, ns) for ns in wanted]
        elif wanted is None:
            self._discover()
            self.create_timer(DISCOVERY_PERIOD_S, self._discover)
        self.create_timer(float(p["poll_period_s"]), self.on_poll)
        self.create_timer(1.0, self.on_heartbeat)
        serving = ("" if not self.pool else
                   "; serving every run on the domain" if wanted is None else
                   f"; serving runs {', '.join(wanted)}")
        self.get_logger().info(f"trainer worker {self.name} ready{serving}")

    def _discover(self) -> None:
        """Serve every namespace with a manager's job service (runs:=auto)."""
        known = {r.ns for r in self.runs}
        suffix = "/" + GET_JOB
        for name, types in self.get_service_names_and_types():
            if name.endswith(suffix) and "std_srvs/srv/Trigger" in types:
                ns = name[:-len(suffix)] or "/"
                if ns not in known:
                    known.add(ns)
                    self.runs.append(_Run(self, ns))
                    self.get_logger().info(f"found a run in {ns}: serving it")

    def on_weights(self, msg: UInt8MultiArray) -> None:
        blob = bytes(msg.data)
        try:
            meta = check_blob(blob, self.max_blob)
        except WireError as exc:
            self.get_logger().error(f"dropped job weights: {exc}")
            return
        if "sha256" in meta:
            # by content and job: job ids repeat from run to run, and two siblings can inherit
            # the same tensors for bodies that differ only in passive voxels (the header, which
            # names the body, differs)
            self.blobs[(meta["sha256"], meta.get("job_id"))] = blob
            while len(self.blobs) > 64 * max(1, len(self.runs)):
                self.blobs.pop(next(iter(self.blobs)))

    def inherited(self, job: dict) -> bytes | None:
        """Return the job's inherited weights if they have arrived (its sha256, its job id)."""
        return self.blobs.get((job["init_sha256"], job["job_id"]))

    # ---- asking for jobs ---------------------------------------------------------------------
    def on_poll(self) -> None:
        if self.thread is not None and not self.thread.is_alive():
            self.thread = None
        if self.job is not None and self.thread is None:
            self._maybe_start()
            return
        if self.request is not None and time.monotonic() - self.request_since > \
                REQUEST_TIMEOUT_S:
            # the manager went away mid-call (killed, restarting): forget the call, ask again
            self.request_run.client.remove_pending_request(self.request)
            self.request = None
        if self.job is not None or self.request is not None or self.thread is not None:
            return
        if time.monotonic() - self.failed_at < self.retry_after:
            return
        self.round = self._order()
        self._ask_next()

    def _order(self) -> list[_Run]:
        """Return the runs to ask in turn: most queued first, ties round robin after the last."""
        if not self.pool:
            return list(self.runs)
        runs = [r for r in self.runs if r.heard()]  # a run's status says what it has queued
        n = len(self.runs)
        last = self.runs.index(self.last_served) if self.last_served in self.runs else -1
        return sorted(runs, key=lambda r: (-r.queued(), (self.runs.index(r) - last - 1) % n))

    def _ask_next(self) -> None:
        while self.round:
            run = self.round.pop(0)
            if run.client.service_is_ready():
                self.request, self.request_run = run.client.call_async(Trigger.Request()), run
                self.request_since = time.monotonic()
                self.request.add_done_callback(self.on_job)
                return

    def on_job(self, future) -> None:
        if future is not self.request:
            return  # an abandoned call
        self.request, run = None, self.request_run
        resp = future.result()
        if resp is None or not resp.success:
            self._ask_next()  # the next run of this round, at once
            return
        try:
            job = decode_json("job", resp.message)
        except WireError as exc:
            self.get_logger().error(f"dropped a job from {run.label}: {exc}")
            self._ask_next()
            return
        self.round = []
        self.job_run, self.job = run, job
        self.last_served = run
        run.claimed(job["run_id"])
        self.job_since = time.monotonic()
        with self.lock:
            self.busy_since, self.busy_wall = self.job_since, time.time()
        self.progress = {"update": 0, "eval_return": None}
        self._beat("training")  # claim the lease at once (other runs' managers answered too)
        self._maybe_start()

    # ---- the job -----------------------------------------------------------------------------
    def _maybe_start(self) -> None:
        job, run = self.job, self.job_run
        blob = None
        if job["init_sha256"] is not None:
            blob = self.inherited(job)
            if blob is None:
                if time.monotonic() - self.job_since > self.weights_timeout:
                    self.get_logger().error(f"no weights for job {job['job_id']}; giving it back")
                    self._beat("released")
                    self._account("released")
                    self.job = None
                return
        try:
            task = Job.from_json(job, blob)
        except (TypeError, ValueError) as exc:
            self.get_logger().error(f"dropped job {job['job_id']}: {exc}")
            self._beat("released")
            self._account("dropped")
            self.job = None
            return
        where = f" in {run.label}" if self.pool else ""
        self.get_logger().info(f"training robot {task.robot_id} (job {task.job_id}) of run "
                               f"{job['run_id']}{where}")
        self.thread = threading.Thread(target=self._train, args=(task, job, run), daemon=True)
        self.thread.start()

    def _train(self, job: Job, lease: dict, run: _Run) -> None:
        try:
            def on_eval(entry):
                self.progress = {"update": entry["update"], "eval_return": entry["eval_return"]}
            make_envs = None
            if self.bridges is not None:
                bridge = self.bridges.pick()  # one bridge per job: training and evaluation
                make_envs = lambda spec: RemoteEnvs(self.bridges, spec, job.robot_id,  # noqa: E731
                                                    bridge)
            res = train_job(job, on_eval=on_eval, should_stop=self.stopping.is_set,
                            make_envs=make_envs)
            res.worker, res.run_id, res.lease_token = (self.name, lease["run_id"],
                                                       lease["lease_token"])
            msg = UInt8MultiArray()
            msg.data = res.to_blob(job.method)
            run.pub_result.publish(msg)
            self._account("result")
            self.get_logger().info(f"robot {job.robot_id}: fitness {res.fitness:.3f} sent")
        except TrainingCancelled:
            pass  # close() gives the lease back
        except Exception as exc:  # noqa: BLE001 - a failed job must not kill the worker
            self.get_logger().error(f"job {job.job_id} failed: {exc}; giving it back")
            self._beat("released")
            self._account("failed")
            self.failed_at = time.monotonic()
        finally:
            if not self.stopping.is_set():
                self.job = None

    def _beat(self, state: str) -> None:
        job, run = self.job, self.job_run  # the training thread may clear the job at any moment
        if job is None:
            return
        beat = {"schema": "codesign_ros/heartbeat/2", "worker": self.name,
                "job_id": job["job_id"], "state": state, "run_id": job["run_id"],
                "lease_token": job["lease_token"], **self.progress}
        run.pub_progress.publish(String(data=encode_json("heartbeat", beat)))

    def on_heartbeat(self) -> None:
        if self.job is not None:
            self._beat("training")

    # ---- how busy it was ---------------------------------------------------------------------
    def _account(self, outcome: str) -> None:
        """Count the busy time of the current job once, as it ends (result sent, or given back)."""
        job, run = self.job, self.job_run
        with self.lock:
            if self.busy_since is None or job is None:
                return
            busy = time.monotonic() - self.busy_since
            self.jobs.append({"run": run.label, "run_id": job["run_id"],
                              "job_id": job["job_id"], "outcome": outcome,
                              "start": round(self.busy_wall, 3),
                              "end": round(self.busy_wall + busy, 3), "busy_s": round(busy, 3)})
            self.busy_since = None

    def stats(self) -> dict:
        with self.lock:
            jobs = list(self.jobs)
            busy = sum(j["busy_s"] for j in jobs)
            if self.busy_since is not None:
                busy += time.monotonic() - self.busy_since
        alive = time.monotonic() - self.started
        served = [j for j in jobs if j["outcome"] == "result"]
        return {"schema": "codesign_ros/worker_stats/1", "worker": self.name,
                "runs": [r.label for r in self.runs],
                "jobs_served": len(served),
                "jobs_by_run": dict(sorted(Counter(j["run"] for j in served).items())),
                "run_ids": sorted({j["run_id"] for j in served}),
                "busy_s": round(busy, 3), "alive_s": round(alive, 3),
                "busy_fraction": round(busy / alive, 4) if alive > 0 else 0.0,
                "jobs": jobs}

    def close(self) -> None:
        # stop the training thread before the interpreter exits: native code (the simulator,
        # torch) must not be running in a thread while the process shuts down
        self.stopping.set()
        if self.thread is not None:
            self.thread.join(timeout=30)
        job = self.job
        if job is not None:
            self._beat("released")
            self._account("released")
            self.get_logger().info(f"gave job {job['job_id']} back")
        if self.bridges is not None and (self.thread is None or not self.thread.is_alive()):
            self.bridges.destroy()
        s = self.stats()
        self.get_logger().info(
            f"served {s['jobs_served']} jobs from {len(s['run_ids'])} runs; busy "
            f"{s['busy_s']:.1f} s of {s['alive_s']:.1f} s ({100 * s['busy_fraction']:.0f}%)")
        if self.stats_file:
            try:
                atomic_write_json(self.stats_file, s)
            except OSError as exc:
                self.get_logger().error(f"cannot write {self.stats_file}: {exc}")


def pool_stats(stats: list[dict]) -> dict:
    """Sum the stats files of a pool's workers: its busy fraction, and the jobs of each run.

    ``busy_fraction``: the workers' busy seconds over their alive seconds. ``window_busy_fraction``:
    over the window from the pool's first claim to its last result, in which it had runs to serve
    (its start-up and the wait for the last stop left out).
    """
    jobs = [j for s in stats for j in s["jobs"]]
    busy = sum(s["busy_s"] for s in stats)
    alive = sum(s["alive_s"] for s in stats)
    window = (max(j["end"] for j in jobs) - min(j["start"] for j in jobs)) if jobs else 0.0
    by_run = Counter()
    for s in stats:
        by_run.update(s["jobs_by_run"])
    return {"workers": len(stats), "jobs_served": sum(s["jobs_served"] for s in stats),
            "jobs_by_run": dict(sorted(by_run.items())),
            "jobs_by_worker": {s["worker"]: s["jobs_by_run"] for s in stats},
            "busy_s": round(busy, 3), "alive_s": round(alive, 3), "window_s": round(window, 3),
            "busy_fraction": round(busy / alive, 4) if alive > 0 else 0.0,
            "window_busy_fraction": round(busy / (len(stats) * window), 4) if window > 0 else 0.0}


def main(args=None):
    node_main(TrainerWorker, "trainer_worker", (), args)


if __name__ == "__main__":
    main()
