"""trainer_worker: pulls a job when idle, trains the robot with PPO, returns the weights.

    ros2 run codesign_ros trainer_worker [--ros-args -p worker_name:=gpu-box-1]
    ros2 run codesign_ros trainer_worker --ros-args -p simulator_bridges:=sim1,sim2

Any number of workers, started and stopped at any time. Training runs in a thread so the node
keeps answering (heartbeats every second); SIGINT/SIGTERM give the current lease back. The
simulator runs in this process unless ``simulator_bridges`` names bridges (round robin per job).

A worker serves one run at a time, the one its current job came from: its heartbeats and its
result carry that job's run id and lease token, and its log names the run.
"""
from __future__ import annotations

import os
import socket
import threading
import time

from rclpy.node import Node
from std_msgs.msg import String, UInt8MultiArray
from std_srvs.srv import Trigger

from ..evolution import Job, train_job
from ..ppo import TrainingCancelled
from ..wire import DEFAULT_MAX_BLOB, WireError, check_blob, decode_json, encode_json
from .common import GET_JOB, JOB_WEIGHTS, LATCHED, PROGRESS, RELIABLE, RESULTS, declare, node_main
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
}


class TrainerWorker(Node):
    def __init__(self):
        super().__init__("trainer_worker")
        p = declare(self, PARAMETERS)
        self.finished, self.exit_code = False, 0
        self.name = p["worker_name"] or f"{socket.gethostname()}-{os.getpid()}"
        self.max_blob = int(p["max_blob_bytes"])
        self.weights_timeout = float(p["weights_timeout_s"])
        self.client = self.create_client(Trigger, GET_JOB)
        self.pub_result = self.create_publisher(UInt8MultiArray, RESULTS, RELIABLE)
        self.pub_progress = self.create_publisher(String, PROGRESS, RELIABLE)
        self.create_subscription(UInt8MultiArray, JOB_WEIGHTS, self.on_weights, LATCHED)
        self.blobs: dict[str, bytes] = {}
        self.request = None                    # pending get_job future
        self.request_since = 0.0
        self.job: dict | None = None           # job payload, waiting for weights or training
        self.job_since = 0.0
        self.thread: threading.Thread | None = None
        self.stopping = threading.Event()
        self.progress = {"update": 0, "eval_return": None}
        self.retry_after = float(p["retry_after_failure_s"])
        self.failed_at = -1e9
        bridges = [b.strip() for b in str(p["simulator_bridges"]).split(",") if b.strip()]
        self.bridges = None
        if bridges:
            self.bridges = BridgeClient(f"{self.get_name()}_sim", bridges,
                                        float(p["bridge_timeout_s"]), self.max_blob,
                                        self.stopping.is_set, self.get_namespace())
        self.create_timer(float(p["poll_period_s"]), self.on_poll)
        self.create_timer(1.0, self.on_heartbeat)
        self.get_logger().info(f"trainer worker {self.name} ready")

    def on_weights(self, msg: UInt8MultiArray) -> None:
        blob = bytes(msg.data)
        try:
            meta = check_blob(blob, self.max_blob)
        except WireError as exc:
            self.get_logger().error(f"dropped job weights: {exc}")
            return
        if "sha256" in meta:  # by content: job ids repeat from run to run
            self.blobs[meta["sha256"]] = blob
            while len(self.blobs) > 64:
                self.blobs.pop(next(iter(self.blobs)))

    def on_poll(self) -> None:
        if self.thread is not None and not self.thread.is_alive():
            self.thread = None
        if self.job is not None and self.thread is None:
            self._maybe_start()
            return
        if self.request is not None and time.monotonic() - self.request_since > 10.0:
            # the manager went away mid-call (killed, restarting): forget the call, ask again
            self.client.remove_pending_request(self.request)
            self.request = None
        if self.job is not None or self.request is not None or self.thread is not None:
            return
        if not self.client.service_is_ready():
            return
        if time.monotonic() - self.failed_at < self.retry_after:
            return
        self.request = self.client.call_async(Trigger.Request())
        self.request_since = time.monotonic()
        self.request.add_done_callback(self.on_job)

    def on_job(self, future) -> None:
        if future is not self.request:
            return  # an abandoned call
        self.request = None
        resp = future.result()
        if resp is None or not resp.success:
            return
        try:
            self.job = decode_json("job", resp.message)
        except WireError as exc:
            self.get_logger().error(f"dropped a job: {exc}")
            return
        self.job_since = time.monotonic()
        self.progress = {"update": 0, "eval_return": None}
        self._beat("training")  # claim the lease at once (other runs' managers answered too)
        self._maybe_start()

    def _maybe_start(self) -> None:
        job = self.job
        blob = None
        if job["init_sha256"] is not None:
            blob = self.blobs.get(job["init_sha256"])
            if blob is None:
                if time.monotonic() - self.job_since > self.weights_timeout:
                    self.get_logger().error(f"no weights for job {job['job_id']}; giving it back")
                    self._beat("released")
                    self.job = None
                return
        try:
            task = Job.from_json(job, blob)
        except (TypeError, ValueError) as exc:
            self.get_logger().error(f"dropped job {job['job_id']}: {exc}")
            self._beat("released")
            self.job = None
            return
        self.get_logger().info(f"training robot {task.robot_id} (job {task.job_id}) of run "
                               f"{job['run_id']}")
        self.thread = threading.Thread(target=self._train, args=(task, job), daemon=True)
        self.thread.start()

    def _train(self, job: Job, lease: dict) -> None:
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
            self.pub_result.publish(msg)
            self.get_logger().info(f"robot {job.robot_id}: fitness {res.fitness:.3f} sent")
        except TrainingCancelled:
            pass  # close() gives the lease back
        except Exception as exc:  # noqa: BLE001 - a failed job must not kill the worker
            self.get_logger().error(f"job {job.job_id} failed: {exc}; giving it back")
            self._beat("released")
            self.failed_at = time.monotonic()
        finally:
            if not self.stopping.is_set():
                self.job = None

    def _beat(self, state: str) -> None:
        job = self.job  # the training thread may clear it at any moment
        if job is None:
            return
        beat = {"schema": "codesign_ros/heartbeat/2", "worker": self.name,
                "job_id": job["job_id"], "state": state, "run_id": job["run_id"],
                "lease_token": job["lease_token"], **self.progress}
        self.pub_progress.publish(String(data=encode_json("heartbeat", beat)))

    def on_heartbeat(self) -> None:
        if self.job is not None:
            self._beat("training")

    def close(self) -> None:
        # stop the training thread before the interpreter exits: native code (the simulator,
        # torch) must not be running in a thread while the process shuts down
        self.stopping.set()
        if self.thread is not None:
            self.thread.join(timeout=30)
        job = self.job
        if job is not None:
            self._beat("released")
            self.get_logger().info(f"gave job {job['job_id']} back")
        if self.bridges is not None and (self.thread is None or not self.thread.is_alive()):
            self.bridges.destroy()


def main(args=None):
    node_main(TrainerWorker, "trainer_worker", (), args)


if __name__ == "__main__":
    main()
