"""A trainer worker's decisions, without ROS.

Which run to ask for a job, when to give up on a run or on a call, whether the worker still
holds its lease, how busy it has been.

The node (nodes/trainer_worker.py) tells a ``WorkerPlan`` what it hears and does what the plan
says; the clocks are injected, so test/test_worker_plan.py drives it through faults in
microseconds, as test_leases.py drives the manager's lease book.

Words, each for one thing:

- a *run* is one evolution manager's co-design, known by the namespace of its get_job service
  (its ``label``). Its status message (latched, once a second) gives its run id, its queued
  jobs, whether it has finished, and who holds each claimed lease (``holders``);
- a *lease* is what the worker holds: one job of one run as get_job's answer gave it (the
  ``payload``, which ``evolution.Job.from_json`` reads), with the run id and the lease token
  that its heartbeats and its result carry back;
- a *job* (``evolution.Job``) is what trains.

Bounds a pool relies on (test_worker_plan.py checks each):

- a run whose status says it has finished is not asked again from the next poll on; a run
  with no status for ``status_fresh_s`` (3 s: its manager is dead or cut off) is not asked
  until it speaks again, and a call pending at it is given up then;
- any get_job call unanswered for ``request_timeout_s`` (10 s) is given up;
- a worker that is not the holder its run's status names for its job stops at that status
  (one heard ``SETTLE_S``, 2 s, after its answer);
- with ``runs:=auto``, a run whose service has left the graph and whose status is stale is
  forgotten;
- the stats are due at start, after each lease ends and every ``stats_period_s`` (5 s): a
  killed worker's stats hold every job it ended.
"""
from __future__ import annotations

import enum
import time
from collections import Counter
from dataclasses import dataclass

from .leases import nonce

STATUS_FRESH_S = 3.0
REQUEST_TIMEOUT_S = 10.0
STATS_PERIOD_S = 5.0
# a status heard this soon after the answer may have been published before it (status and
# answer travel apart): it does not count against the lease
SETTLE_S = 2.0


class LeaseOutcome(enum.StrEnum):
    """How a worker's lease ended (``WorkerPlan.end``; its stats count each)."""

    RESULT = "result"      # trained, and its result sent
    RELEASED = "released"  # given back untrained: its inherited weights never came, or the
                           # worker is stopping
    FAILED = "failed"      # training raised: given back, and asking pauses retry_after_s
    DROPPED = "dropped"    # the job could not be read: given back untrained
    LOST = "lost"          # its run's status names another holder: training stopped


@dataclass
class RunStatus:
    """One run id's latest status, as heard by this worker."""

    heard: float
    queued: int
    finished: bool
    holders: dict[str, str]


def parse_status(status) -> tuple[str, int, bool, dict[str, str]]:
    """Return (run id, queued jobs, finished, holders) of a decoded status; ValueError if bad."""
    try:
        run_id, queued, finished = status["run_id"], status["queued"], status["finished"]
        holders = status.get("holders", {})
    except (KeyError, TypeError, AttributeError) as exc:
        raise ValueError(f"not a status: {exc!r}") from None
    if not (isinstance(run_id, str) and isinstance(queued, list) and isinstance(finished, bool)
            and isinstance(holders, dict)
            and all(isinstance(v, str) for v in holders.values())):
        raise ValueError("run_id, queued, finished or holders of the wrong type")
    return run_id, len(queued), finished, holders


class Run:
    """One run the worker serves, and its statuses by run id.

    A namespace may host one run after another, or two at once.
    """

    def __init__(self, label: str):
        self.label = label
        self.statuses: dict[str, RunStatus] = {}

    def fresh(self, now: float, within: float) -> list[RunStatus]:
        return [s for s in self.statuses.values() if now - s.heard < within]

    def open(self, now: float, within: float) -> bool:
        """Whether a run here is alive and unfinished, by its statuses."""
        return any(not s.finished for s in self.fresh(now, within))

    def queued(self, now: float, within: float) -> int:
        return sum(s.queued for s in self.fresh(now, within) if not s.finished)


@dataclass
class Lease:
    """The job this worker holds, and where it came from."""

    run: str                     # the run's label
    payload: dict                # get_job's answer
    since: float                 # when it was answered (the plan's clock)
    wall: float                  # the same, wall clock (the stats' start)
    training: bool = False

    @property
    def job_id(self) -> str:
        return self.payload["job_id"]

    @property
    def run_id(self) -> str:
        return self.payload["run_id"]

    @property
    def token(self) -> str:
        return self.payload["lease_token"]


class WorkerPlan:
    """What one worker does next.

    ``pool`` False: it serves only its own namespace's run(s), asked whatever their status says
    (one label; its manager may speak after the worker's first poll).
    """

    def __init__(self, name: str, clock=time.monotonic, wall=time.time, *, pool: bool = True,
                 status_fresh_s: float = STATUS_FRESH_S,
                 request_timeout_s: float = REQUEST_TIMEOUT_S, retry_after_s: float = 5.0,
                 weights_timeout_s: float = 30.0, stats_period_s: float = STATS_PERIOD_S):
        self.name, self.clock, self.wall, self.pool = name, clock, wall, pool
        self.status_fresh = float(status_fresh_s)
        self.request_timeout = float(request_timeout_s)
        self.retry_after = float(retry_after_s)
        self.weights_timeout = float(weights_timeout_s)
        self.stats_period = float(stats_period_s)
        self.started = clock()
        self.runs: dict[str, Run] = {}
        self.labels: list[str] = []       # every run ever served, in the order found
        self.lease: Lease | None = None
        self.request: str | None = None   # the run a get_job call is pending at
        self.request_since = 0.0
        self.round: list[str] = []        # runs still to ask in this poll round
        self.last_served: str | None = None
        self.failed_at = float("-inf")
        self.jobs: list[dict] = []        # per lease: run, ids, start, end, outcome
        self.stats_at = float("-inf")   # due at once: a file from the start

    # ---- runs -----------------------------------------------------------------------------
    def add_run(self, label: str) -> bool:
        """Serve the run at ``label``; False if it is served already."""
        if label in self.runs:
            return False
        self.runs[label] = Run(label)
        if label not in self.labels:
            self.labels.append(label)
        return True

    def hear(self, label: str, status: dict) -> str | None:
        """Take a run's status; return its run id if it is the first heard from it.

        ValueError for a malformed one (the caller logs it; nothing changes).
        """
        run_id, queued, finished, holders = parse_status(status)
        run = self.runs[label]
        new = run_id not in run.statuses
        run.statuses[run_id] = RunStatus(self.clock(), queued, finished, holders)
        return run_id if new else None

    def forgettable(self, present: set[str]) -> list[str]:
        """Return the runs to forget (``runs:=auto``).

        Those gone from the graph (not in ``present``), silent for ``status_fresh_s``, and
        holding neither the lease nor a pending call.
        """
        now = self.clock()
        busy = {self.request, self.lease.run if self.lease else None}
        return [label for label, run in self.runs.items()
                if label not in present and label not in busy
                and not run.fresh(now, self.status_fresh)]

    def forget(self, label: str) -> None:
        self.runs.pop(label, None)
        self.round = [r for r in self.round if r != label]

    # ---- asking for a job -----------------------------------------------------------------
    def idle(self) -> bool:
        """Whether to start a round of get_job calls now."""
        return (self.lease is None and self.request is None
                and self.clock() - self.failed_at >= self.retry_after)

    def start_round(self) -> None:
        """Line up the runs to ask: most queued first, ties round robin after the last served.

        In a pool only runs whose fresh status says they are open.
        """
        labels = list(self.runs)
        if not self.pool:
            self.round = labels
            return
        now = self.clock()
        last = labels.index(self.last_served) if self.last_served in labels else -1
        n = len(labels)
        asked = [label for label in labels if self.runs[label].open(now, self.status_fresh)]
        self.round = sorted(asked, key=lambda label: (
            -self.runs[label].queued(now, self.status_fresh), (labels.index(label) - last - 1) % n))

    def next_call(self, ready=lambda label: True) -> str | None:
        """Return the next run of the round to call (its service ``ready``), or None."""
        while self.round:
            label = self.round.pop(0)
            if label in self.runs and ready(label):
                self.request, self.request_since = label, self.clock()
                return label
        return None

    def call_overdue(self) -> bool:
        """Whether to give up the pending call.

        It is, unanswered for ``request_timeout_s``, or (in a pool) its run has fallen silent
        or finished meanwhile.
        """
        if self.request is None:
            return False
        now = self.clock()
        if now - self.request_since > self.request_timeout:
            return True
        run = self.runs.get(self.request)
        return self.pool and (run is None or not run.open(now, self.status_fresh))

    def give_up_call(self) -> None:
        self.request = None

    def late_answer(self, label: str, payload: dict) -> Lease | None:
        """Take a job that answers a call given up on, or None: the worker gives it back.

        Its manager holds the job for this worker until the claim timeout: dropped, it would
        wait there unclaimed. It is taken when the worker holds no lease and asks no other run
        (the call was given up because the run fell silent; it has spoken since).
        """
        if self.lease is not None or self.request is not None or label not in self.runs:
            return None
        self.request = label
        return self.answered(payload)

    def answered(self, payload: dict | None) -> Lease | None:
        """Take the pending call's answer: a job (its payload), or None (refused, not a job).

        A job ends the round and is held as the lease; after None, ``next_call`` asks the
        round's next run at once.
        """
        label, self.request = self.request, None
        if payload is None or label is None:
            return None
        self.round = []
        self.last_served = label
        now = self.clock()
        self.lease = Lease(label, payload, now, self.wall())
        status = self.runs[label].statuses.get(payload["run_id"])
        if status is not None:  # one fewer queued there until its next status
            status.queued = max(0, status.queued - 1)
        return self.lease

    # ---- the lease ------------------------------------------------------------------------
    def lost(self) -> str | None:
        """Return why the lease is not this worker's any more, or None if it may be.

        Only a status heard ``SETTLE_S`` after the answer that names another holder of the job
        says so: one that names none may predate this worker's claim.
        """
        lease = self.lease
        if lease is None:
            return None
        run = self.runs.get(lease.run)
        status = run.statuses.get(lease.run_id) if run is not None else None
        if status is None or status.heard < lease.since + SETTLE_S:
            return None
        holder = status.holders.get(lease.job_id)
        if holder is not None and holder != nonce(lease.token):
            return f"its run's status names another holder of job {lease.job_id}"
        return None

    def weights_overdue(self) -> bool:
        """Whether the lease's inherited weights have been awaited too long."""
        return (self.lease is not None and not self.lease.training
                and self.clock() - self.lease.since > self.weights_timeout)

    def end(self, outcome: LeaseOutcome, at: float | None = None) -> dict | None:
        """End the lease, and count its busy time (to ``at``, the plan's clock, if given).

        FAILED pauses asking for ``retry_after_s``.
        """
        lease, self.lease = self.lease, None
        if lease is None:
            return None
        end = self.clock() if at is None else at
        busy = max(0.0, end - lease.since)
        entry = {"run": lease.run, "run_id": lease.run_id, "job_id": lease.job_id,
                 "outcome": outcome, "start": round(lease.wall, 3),
                 "end": round(lease.wall + busy, 3), "busy_s": round(busy, 3)}
        self.jobs.append(entry)
        self.stats_at = float("-inf")  # written at the next poll: a kill loses no ended job
        if outcome is LeaseOutcome.FAILED:
            self.failed_at = end
        return entry

    # ---- how busy it was ------------------------------------------------------------------
    def stats(self) -> dict:
        now = self.clock()
        jobs = list(self.jobs)
        busy = sum(j["busy_s"] for j in jobs)
        if self.lease is not None:
            busy += now - self.lease.since
        alive = now - self.started
        served = [j for j in jobs if j["outcome"] == LeaseOutcome.RESULT]
        return {"schema": "codesign_ros/worker_stats/1", "worker": self.name,
                "runs": list(self.labels), "jobs_served": len(served),
                "jobs_by_run": dict(sorted(Counter(j["run"] for j in served).items())),
                "run_ids": sorted({j["run_id"] for j in served}),
                "busy_s": round(busy, 3), "alive_s": round(alive, 3),
                "busy_fraction": round(busy / alive, 4) if alive > 0 else 0.0,
                "jobs": jobs}

    def stats_due(self) -> bool:
        """Whether to write the stats file now (see the module's bounds)."""
        now = self.clock()
        if now - self.stats_at < self.stats_period:
            return False
        self.stats_at = now
        return True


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
