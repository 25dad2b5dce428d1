"""Pull-based job leasing (no ROS): who trains which robot, until when.

A job is leased to one worker with a deadline; the worker's heartbeats move the deadline; an
expired lease puts the job back in the queue. Completion is idempotent by job id: the first
result counts, a duplicate or a late one after a re-lease is reported as such and ignored.
"""
from __future__ import annotations

import time
from dataclasses import dataclass


@dataclass
class Lease:
    job_id: str
    worker: str
    deadline: float
    attempts: int


class LeaseBook:
    def __init__(self, lease_timeout: float, clock=time.monotonic):
        if lease_timeout <= 0:
            raise ValueError("lease_timeout must be > 0")
        self.timeout = float(lease_timeout)
        self.clock = clock
        self.queue: list[str] = []          # jobs waiting for a worker, in order
        self.leases: dict[str, Lease] = {}  # jobs being trained
        self.done: set[str] = set()
        self._attempts: dict[str, int] = {}

    def add(self, job_id: str) -> None:
        if job_id not in self.done and job_id not in self.leases and job_id not in self.queue:
            self.queue.append(job_id)

    def lease(self, worker: str) -> Lease | None:
        """Return the next queued job for ``worker``, or None (call expire() first to requeue)."""
        if not self.queue:
            return None
        job_id = self.queue.pop(0)
        self._attempts[job_id] = self._attempts.get(job_id, 0) + 1
        lease = Lease(job_id, worker, self.clock() + self.timeout, self._attempts[job_id])
        self.leases[job_id] = lease
        return lease

    def heartbeat(self, job_id: str, worker: str) -> bool:
        lease = self.leases.get(job_id)
        if lease is None or lease.worker != worker:
            return False
        lease.deadline = self.clock() + self.timeout
        return True

    def release(self, job_id: str, worker: str) -> bool:
        """Give a worker's lease back (shutdown): the job returns to the front of the queue."""
        lease = self.leases.get(job_id)
        if lease is None or lease.worker != worker:
            return False
        del self.leases[job_id]
        self.queue.insert(0, job_id)
        return True

    def complete(self, job_id: str) -> str:
        """Return 'accepted' for a job's first result to arrive, else 'duplicate' or 'unknown'."""
        if job_id in self.done:
            return "duplicate"
        if job_id not in self.leases and job_id not in self.queue:
            return "unknown"
        self.leases.pop(job_id, None)
        if job_id in self.queue:
            self.queue.remove(job_id)  # a late result of an expired lease still counts once
        self.done.add(job_id)
        return "accepted"

    def expire(self) -> list[Lease]:
        now = self.clock()
        expired = [lease for lease in self.leases.values() if lease.deadline < now]
        for lease in expired:
            del self.leases[lease.job_id]
            self.queue.append(lease.job_id)
        return expired

    @property
    def idle(self) -> bool:
        return not self.queue and not self.leases
