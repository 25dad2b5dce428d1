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
once if the first has no job. A worker holds one lease at a time: its heartbeats and its result
go to the namespace the job came from, with that job's run id and lease token, and its log
names the run. It stops training a job whose run's status names another holder of its lease.
It writes how busy it has been to ``stats_file`` every 5 s and at shutdown, and says so at
shutdown.

What it decides (which run to ask, when to give up a run or a call, whether it still holds its
lease, its stats) is codesign_ros/pool.py's WorkerPlan, without ROS; this node hears, sends
and trains.
"""
from __future__ import annotations

import json
import os
import socket
import threading
import time

from rclpy.node import Node
from rclpy.validate_namespace import validate_namespace
from std_msgs.msg import String, UInt8MultiArray
from std_srvs.srv import Trigger

from ..evolution import Job, train_job
from ..fsutil import atomic_write_json
from ..pool import LeaseOutcome, WorkerPlan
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
    "stats_file": ("", "JSON file of jobs served, busy and alive seconds, written every 5 s and "
                       "at shutdown; empty: none"),
}
AUTO = "auto"
DISCOVERY_PERIOD_S = 2.0
ABANDONED_KEEP_S = 120.0  # how long a call given up on may still be answered (then forgotten)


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


class _Endpoints:
    """One run's ROS side: its manager's job service and its topics.

    ``ns`` None: relative names, the node's own namespace.
    """

    def __init__(self, node: TrainerWorker, ns: str | None, label: str):
        name = (lambda leaf: leaf) if ns is None else (lambda leaf: f"{ns.rstrip('/')}/{leaf}")
        self.client = node.create_client(Trigger, name(GET_JOB))
        self.pub_result = node.create_publisher(UInt8MultiArray, name(RESULTS), RELIABLE)
        self.pub_progress = node.create_publisher(String, name(PROGRESS), RELIABLE)
        self.subs = [
            node.create_subscription(UInt8MultiArray, name(JOB_WEIGHTS), node.on_weights,
                                     LATCHED),
            node.create_subscription(String, name(STATUS),
                                     lambda msg: node.on_status(label, msg), LATCHED)]

    def destroy(self, node: Node) -> None:
        node.destroy_client(self.client)
        node.destroy_publisher(self.pub_result)
        node.destroy_publisher(self.pub_progress)
        for sub in self.subs:
            node.destroy_subscription(sub)


class TrainerWorker(Node):
    def __init__(self):
        super().__init__("trainer_worker")
        p = declare(self, PARAMETERS)
        self.finished, self.exit_code = False, 0
        self.name = p["worker_name"] or f"{socket.gethostname()}-{os.getpid()}"
        self.max_blob = int(p["max_blob_bytes"])
        self.stats_file = str(p["stats_file"])
        wanted = parse_runs(str(p["runs"]))
        self.pool = wanted != []  # serving named or discovered runs, not just its own namespace
        self.plan = WorkerPlan(self.name, pool=self.pool,
                               retry_after_s=float(p["retry_after_failure_s"]),
                               weights_timeout_s=float(p["weights_timeout_s"]))
        self.blobs: dict[tuple[str, str | None], bytes] = {}  # (sha256, job id) -> blob
        self.endpoints: dict[str, _Endpoints] = {}  # run label -> its ROS side
        self.call = None                       # the pending get_job future
        self.abandoned: dict = {}              # calls given up on: future -> (run, when)
        # the training thread, its cancel flag and its outcome (set by it, read by the timers:
        # only the executor's thread touches the plan)
        self.thread: threading.Thread | None = None
        self.cancel = threading.Event()
        self.stopping = threading.Event()
        self.outcome: tuple[LeaseOutcome, float] | None = None
        self.progress = {"update": 0, "eval_return": None}
        bridges = [b.strip() for b in str(p["simulator_bridges"]).split(",") if b.strip()]
        self.bridges = None
        if bridges:
            self.bridges = BridgeClient(f"{self.get_name()}_sim", bridges,
                                        float(p["bridge_timeout_s"]), self.max_blob,
                                        self.stopping.is_set, self.get_namespace())
        if not self.pool:
            self._serve(None)
        elif wanted:
            for ns in wanted:
                self._serve(ns)
        else:
            self._discover()
            self.create_timer(DISCOVERY_PERIOD_S, self._discover)
        self.create_timer(float(p["poll_period_s"]), self.on_poll)
        self.create_timer(1.0, self.on_heartbeat)
        serving = ("" if not self.pool else
                   "; serving every run on the domain" if wanted is None else
                   f"; serving runs {', '.join(wanted)}")
        self.get_logger().info(f"trainer worker {self.name} ready{serving}")

    # ---- the runs ----------------------------------------------------------------------------
    def _serve(self, ns: str | None) -> None:
        label = ns if ns is not None else self.get_namespace()
        if self.plan.add_run(label):
            self.endpoints[label] = _Endpoints(self, ns, label)

    def _discover(self) -> None:
        """Serve every namespace with a manager's job service (runs:=auto).

        Forget the runs that have left the graph and fallen silent.
        """
        suffix, present = "/" + GET_JOB, set()
        for name, types in self.get_service_names_and_types():
            if name.endswith(suffix) and "std_srvs/srv/Trigger" in types:
                present.add(name[:-len(suffix)] or "/")
        for ns in sorted(present - set(self.endpoints)):
            self._serve(ns)
            self.get_logger().info(f"found a run in {ns}: serving it")
        for label in self.plan.forgettable(present):
            self.plan.forget(label)
            self.endpoints.pop(label).destroy(self)
            self.get_logger().info(f"the run in {label} is gone: no longer serving it")

    def on_status(self, label: str, msg: String) -> None:
        if label not in self.plan.runs:
            return  # forgotten, its subscription not yet gone
        try:
            first = self.plan.hear(label, json.loads(msg.data))
        except ValueError as exc:  # JSONDecodeError is one
            self.get_logger().error(f"dropped a status message of {label}: {exc!r}",
                                    throttle_duration_sec=30)
            return
        if first is not None:
            queued = self.plan.runs[label].statuses[first].queued
            self.get_logger().info(f"run {first} in {label}: {queued} jobs queued")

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
            while len(self.blobs) > 64 * max(1, len(self.endpoints)):
                self.blobs.pop(next(iter(self.blobs)))

    def inherited(self, payload: dict) -> bytes | None:
        """Return a job's inherited weights if they have arrived (its sha256, its job id)."""
        return self.blobs.get((payload["init_sha256"], payload["job_id"]))

    # ---- the poll: what the plan says to do next ---------------------------------------------
    def on_poll(self) -> None:
        plan = self.plan
        if self.thread is not None and not self.thread.is_alive():
            self.thread = None
            outcome, at = self.outcome or (LeaseOutcome.FAILED, time.monotonic())
            self._end(outcome, at)
        why = None if self.cancel.is_set() else plan.lost()
        if why is not None:
            self.get_logger().warning(f"stopped job {plan.lease.job_id} of {plan.lease.run}: "
                                      f"{why}")
            if self.thread is not None:
                self.cancel.set()  # the thread ends; a later poll counts it as lost
            else:
                self._end(LeaseOutcome.LOST)
        elif plan.lease is not None and self.thread is None:
            self._maybe_start()
        if plan.call_overdue():
            # its manager went away mid-call (killed, restarting) or is busy: ask again, and
            # give back a job that still answers the call (on_answer)
            self.get_logger().info(f"gave up the call to {plan.request}: no answer, and its "
                                   "manager silent for 3 s or the call 10 s old")
            self.abandoned[self.call] = (plan.request, time.monotonic())
            self.call = None
            plan.give_up_call()
        for future, (label, since) in list(self.abandoned.items()):
            if time.monotonic() - since > ABANDONED_KEEP_S:  # no answer will come
                del self.abandoned[future]
                if label in self.endpoints:
                    self.endpoints[label].client.remove_pending_request(future)
        if plan.stats_due():
            self._write_stats()
        if plan.idle():
            plan.start_round()
            self._call_next()

    def _call_next(self) -> None:
        label = self.plan.next_call(lambda r: self.endpoints[r].client.service_is_ready())
        if label is not None:
            self.call = self.endpoints[label].client.call_async(Trigger.Request())
            self.call.add_done_callback(self.on_answer)

    def on_answer(self, future) -> None:
        if future is self.call:
            self.call = None
            label = self.plan.request
            if self.plan.answered(self._job(label, future)) is None:
                self._call_next()  # the next run of this round, at once
                return
        elif future in self.abandoned:
            label = self.abandoned.pop(future)[0]
            payload = self._job(label, future)
            if payload is None:
                return
            if self.plan.late_answer(label, payload) is None:
                self._give_back(label, payload)
                return
            self.get_logger().info(f"took job {payload['job_id']} of {label}: a late answer")
        else:
            return
        self.progress = {"update": 0, "eval_return": None}
        self._beat("training")  # claim the lease at once (other runs' managers answered too)
        self._maybe_start()

    def _job(self, label: str, future) -> dict | None:
        """Return the job a get_job answer carries, or None (refused, or malformed: logged)."""
        resp = future.result()
        if resp is None or not resp.success:
            return None
        try:
            return decode_json("job", resp.message)
        except WireError as exc:
            self.get_logger().error(f"dropped a job from {label}: {exc}")
            return None

    def _give_back(self, label: str, payload: dict) -> None:
        """Release a job this worker will not train (a late answer), so it waits for nobody."""
        if label in self.endpoints:  # else its run is forgotten: its claim timeout frees it
            self._beat("released", label, payload)
            self.get_logger().info(f"gave job {payload['job_id']} of {label} back: a late answer")

    # ---- the lease ---------------------------------------------------------------------------
    def _maybe_start(self) -> None:
        lease = self.plan.lease
        blob = None
        if lease.payload["init_sha256"] is not None:
            blob = self.inherited(lease.payload)
            if blob is None:
                if self.plan.weights_overdue():
                    self.get_logger().error(f"no weights for job {lease.job_id}; giving it back")
                    self._beat("released")
                    self._end(LeaseOutcome.RELEASED)
                return
        try:
            job = Job.from_json(lease.payload, blob)
        except (TypeError, ValueError) as exc:
            self.get_logger().error(f"dropped job {lease.job_id}: {exc}")
            self._beat("released")
            self._end(LeaseOutcome.DROPPED)
            return
        where = f" in {lease.run}" if self.pool else ""
        self.get_logger().info(f"training robot {job.robot_id} (job {job.job_id}) of run "
                               f"{lease.run_id}{where}")
        lease.training = True
        self.outcome = None
        self.thread = threading.Thread(target=self._train, daemon=True,
                                       args=(job, lease.run_id, lease.token,
                                             self.endpoints[lease.run].pub_result))
        self.thread.start()

    def _train(self, job: Job, run_id: str, token: str, pub_result) -> None:
        """Train ``job`` (the training thread); leave its outcome in ``self.outcome``."""
        try:
            def on_eval(entry):
                self.progress = {"update": entry["update"], "eval_return": entry["eval_return"]}
            make_envs = None
            if self.bridges is not None:
                bridge = self.bridges.pick()  # one bridge per job: training and evaluation
                make_envs = lambda spec: RemoteEnvs(self.bridges, spec, job.robot_id,  # noqa: E731
                                                    bridge)
            res = train_job(job, on_eval=on_eval, make_envs=make_envs,
                            should_stop=lambda: self.stopping.is_set() or self.cancel.is_set())
            res.worker, res.run_id, res.lease_token = self.name, run_id, token
            msg = UInt8MultiArray()
            msg.data = res.to_blob(job.method)
            pub_result.publish(msg)
            self.outcome = (LeaseOutcome.RESULT, time.monotonic())
            self.get_logger().info(f"robot {job.robot_id}: fitness {res.fitness:.3f} sent")
        except TrainingCancelled:
            # cancelled: lost, or the worker is stopping (close() gives it back)
            self.outcome = (LeaseOutcome.LOST, time.monotonic())
        except Exception as exc:  # noqa: BLE001 - a failed job must not kill the worker
            self.get_logger().error(f"job {job.job_id} failed: {exc}; giving it back")
            self.outcome = (LeaseOutcome.FAILED, time.monotonic())

    def _end(self, outcome: LeaseOutcome, at: float | None = None) -> None:
        """End the lease (its training thread, if any, has ended)."""
        if outcome is LeaseOutcome.FAILED:
            self._beat("released")
        self.plan.end(outcome, at)
        self.cancel.clear()
        self.outcome = None  # the next lease's heartbeats go out from its answer on

    def _beat(self, state: str, label: str | None = None, payload: dict | None = None) -> None:
        """Publish a heartbeat for the lease, or for the job ``payload`` of run ``label``."""
        progress = {"update": 0, "eval_return": None}
        if payload is None:
            if self.plan.lease is None:
                return
            label, payload, progress = self.plan.lease.run, self.plan.lease.payload, self.progress
        beat = {"schema": "codesign_ros/heartbeat/2", "worker": self.name,
                "job_id": payload["job_id"], "state": state, "run_id": payload["run_id"],
                "lease_token": payload["lease_token"], **progress}
        self.endpoints[label].pub_progress.publish(String(data=encode_json("heartbeat", beat)))

    def on_heartbeat(self) -> None:
        if self.plan.lease is not None and self.outcome is None:
            self._beat("training")

    # ---- how busy it was ---------------------------------------------------------------------
    def _write_stats(self) -> None:
        if self.stats_file:
            try:
                atomic_write_json(self.stats_file, self.plan.stats())
            except OSError as exc:
                self.get_logger().error(f"cannot write {self.stats_file}: {exc}",
                                        throttle_duration_sec=60)

    def close(self) -> None:
        # stop the training thread before the interpreter exits: native code (the simulator,
        # torch) must not be running in a thread while the process shuts down
        self.stopping.set()
        if self.thread is not None:
            self.thread.join(timeout=30)
        lease = self.plan.lease
        if lease is not None:
            if self.outcome is not None and self.outcome[0] is LeaseOutcome.RESULT:
                self._end(LeaseOutcome.RESULT, self.outcome[1])
            else:
                self._beat("released")
                self._end(LeaseOutcome.RELEASED)
                self.get_logger().info(f"gave job {lease.job_id} back")
        if self.bridges is not None and (self.thread is None or not self.thread.is_alive()):
            self.bridges.destroy()
        s = self.plan.stats()
        runs = len(s["run_ids"])
        self.get_logger().info(
            f"served {s['jobs_served']} jobs from {runs} run{'' if runs == 1 else 's'}; busy "
            f"{s['busy_s']:.1f} s of {s['alive_s']:.1f} s ({100 * s['busy_fraction']:.0f}%)")
        self._write_stats()


def main(args=None):
    node_main(TrainerWorker, "trainer_worker", (), args)


if __name__ == "__main__":
    main()
