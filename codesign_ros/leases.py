"""Pull-based job leasing (no ROS): who trains which robot, until when, and with what right.

A job is leased to one worker with a deadline and a fresh lease token; the worker's heartbeats,
which carry the token, move the deadline; an expired lease puts the job back in the queue. A
lease is held for the worker it was handed to until that worker claims it with its first
heartbeat, or until ``claim_timeout`` passes (the answer went to another run's worker, or the
worker died at once): no other worker gets the job meanwhile. Completion is idempotent by job
id: the first result counts, a duplicate or a late one after a re-lease is reported as such
and ignored.

Where two managers share a namespace, both answer a worker's get_job call and the worker takes
the first answer (a refusal comes faster than a job): the other manager's lease is never
claimed. There, and only there, ``lease(reoffer=True)`` hands a lease unclaimed for
``reoffer_after`` seconds out again when the queue is empty.

A job is trained by one worker at a time. When two hold tokens of one job (a re-offer, a claim
that came after its claim timeout, a worker cut off for longer than the lease timeout), the
first claim to arrive holds the lease, and ``holders()`` (in the manager's status) names it by
its token's nonce: the other worker sees it is not the holder and stops.

Tokens are ``<nonce>.<HMAC(run secret, run id / job id / nonce)>``: the manager verifies a token
without remembering it, so after a restart it still recognises the leases its previous life
handed out (a worker's heartbeat then re-claims its job instead of the job being trained twice),
and a node that never held a lease of this run cannot make one up. The secret stays in the run
folder (``lease.key``); it never crosses the wire.
"""
from __future__ import annotations

import enum
import hashlib
import hmac
import json
import secrets
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

from .fsutil import atomic_write_bytes, atomic_write_json

RUN_FILE, KEY_FILE = "run.json", "lease.key"


class Completion(enum.StrEnum):
    """What a result does to its job (``LeaseBook.complete``)."""

    ACCEPTED = "accepted"    # the job's first result: it counts
    FORGED = "forged"        # its token was never handed out for this job by this run
    DUPLICATE = "duplicate"  # the job already has its result
    UNKNOWN = "unknown"      # the job is neither leased nor queued


class LeaseKey:
    """A run's identity (public ``run_id``) and its secret, which mints and checks tokens."""

    def __init__(self, run_id: str, secret: bytes):
        self.run_id = run_id
        self._secret = secret

    @classmethod
    def random(cls) -> LeaseKey:
        return cls(uuid.uuid4().hex, secrets.token_bytes(32))

    @classmethod
    def for_run(cls, out_dir) -> LeaseKey:
        """Load the identity of the run in ``out_dir``, making it the first time.

        ``run.json`` holds the run id; ``lease.key`` (mode 0600) the secret.
        """
        out = Path(out_dir)
        run_file, key_file = out / RUN_FILE, out / KEY_FILE
        if run_file.exists() and key_file.exists():
            try:
                run_id = json.loads(run_file.read_text())["run_id"]
                secret = bytes.fromhex(key_file.read_text().strip())
            except (ValueError, KeyError, TypeError) as exc:
                raise ValueError(f"{out}: unreadable run identity ({exc}); remove {RUN_FILE} "
                                 f"and {KEY_FILE} to give the run a new one") from exc
            return cls(run_id, secret)
        key = cls.random()
        atomic_write_bytes(key_file, key._secret.hex().encode() + b"\n", private=True)
        atomic_write_json(run_file, {"run_id": key.run_id})
        return key

    def _mac(self, job_id: str, nonce: str) -> str:
        text = f"{self.run_id}/{job_id}/{nonce}".encode()
        return hmac.new(self._secret, text, hashlib.sha256).hexdigest()[:32]

    def mint(self, job_id: str) -> str:
        nonce = secrets.token_hex(8)
        return f"{nonce}.{self._mac(job_id, nonce)}"

    def verify(self, job_id: str, token) -> bool:
        """Return whether ``token`` is one this run's manager handed out for ``job_id``."""
        if not isinstance(token, str) or token.count(".") != 1:
            return False
        nonce, mac = token.split(".")
        return hmac.compare_digest(mac, self._mac(job_id, nonce))


def nonce(token: str) -> str:
    """Return the public half of a lease token: what the manager's status names a holder by."""
    return token.partition(".")[0]


@dataclass
class Lease:
    job_id: str
    worker: str
    deadline: float
    attempts: int
    token: str
    claimed: bool = False
    offered_at: float = 0.0


class LeaseBook:
    """The jobs of one run: queued, leased to a worker, or done.

    A lease is handed out with a fresh token and is *unclaimed* until its worker's first
    heartbeat: it expires after ``claim_timeout`` (at most the lease timeout) if no claim comes,
    a claimed one after ``lease_timeout`` without a heartbeat. A valid token of the job claims
    it back from the queue (its lease expired, or the manager restarted), or from an unclaimed
    lease handed to another worker since: that token's worker was answered first and trains
    already.

    Every operation is O(1) but ``expire()`` when a lease is due (O(leases)) and a re-offer
    (O(unclaimed leases)): the manager calls them on every get_job, and heartbeats come from
    every worker every second.
    """

    def __init__(self, lease_timeout: float, clock=time.monotonic, key: LeaseKey | None = None,
                 claim_timeout: float = 5.0, reoffer_after: float = 1.0):
        if lease_timeout <= 0 or claim_timeout <= 0:
            raise ValueError("lease_timeout and claim_timeout must be > 0")
        self.timeout = float(lease_timeout)
        self.claim_timeout = min(float(claim_timeout), self.timeout)
        self.reoffer_after = float(reoffer_after)
        self.clock = clock
        self.key = key or LeaseKey.random()
        self.queue: list[str] = []          # jobs waiting for a worker, in order
        self.leases: dict[str, Lease] = {}  # jobs being trained
        self.done: set[str] = set()
        self._attempts: dict[str, int] = {}
        self._queued: set[str] = set()      # the queue's jobs, to look up
        self._unclaimed: dict[str, Lease] = {}  # the leases not claimed yet, oldest first
        self._due = float("inf")            # no lease's deadline is earlier

    def _hold(self, lease: Lease) -> Lease:
        """Put ``lease`` in the book's leases."""
        self.leases[lease.job_id] = lease
        if not lease.claimed:
            self._unclaimed[lease.job_id] = lease
        self._due = min(self._due, lease.deadline)
        return lease

    def _drop(self, job_id: str) -> Lease:
        """Take ``job_id``'s lease out of the book's leases."""
        self._unclaimed.pop(job_id, None)
        return self.leases.pop(job_id)

    def _dequeue(self, job_id: str) -> None:
        self.queue.remove(job_id)
        self._queued.discard(job_id)

    def add(self, job_id: str) -> None:
        if job_id not in self.done and job_id not in self.leases and job_id not in self._queued:
            self.queue.append(job_id)
            self._queued.add(job_id)

    def lease(self, worker: str = "?", reoffer: bool = False) -> Lease | None:
        """Return the next queued job with a fresh token, or None (call expire() first).

        ``reoffer`` (another manager shares the namespace): with the queue empty, the lease
        unclaimed longest, for at least ``reoffer_after`` seconds, goes out again instead.
        """
        now = self.clock()
        if not self.queue:
            if not reoffer:
                return None
            stale = [held for held in self._unclaimed.values()
                     if now - held.offered_at >= self.reoffer_after]
            if not stale:
                return None
            lease = min(stale, key=lambda held: held.offered_at)  # the first of equals
            lease.token, lease.worker, lease.offered_at = self.key.mint(lease.job_id), worker, now
            lease.deadline = now + self.claim_timeout
            self._due = min(self._due, lease.deadline)
            lease.attempts = self._attempts[lease.job_id] = lease.attempts + 1
            return lease
        job_id = self.queue.pop(0)
        self._queued.discard(job_id)
        self._attempts[job_id] = self._attempts.get(job_id, 0) + 1
        return self._hold(Lease(job_id, worker, now + self.claim_timeout,
                                self._attempts[job_id], self.key.mint(job_id), offered_at=now))

    def heartbeat(self, job_id: str, token: str, worker: str = "?") -> bool:
        """Move the deadline of the lease ``token`` holds; False if it holds none.

        A valid token of a job that waits in the queue, or whose lease nobody has claimed yet,
        claims the job (see the class).
        """
        lease = self.leases.get(job_id)
        if lease is None:
            if job_id not in self._queued or not self.key.verify(job_id, token):
                return False
            self._dequeue(job_id)
            lease = self._hold(Lease(job_id, worker, self.clock() + self.timeout,
                                     self._attempts.get(job_id, 0), token))
        elif token != lease.token and (lease.claimed or not self.key.verify(job_id, token)):
            return False
        if not lease.claimed:
            self._unclaimed.pop(job_id, None)
        lease.worker, lease.claimed, lease.token = worker, True, token
        lease.deadline = self.clock() + self.timeout  # later than it was: _due still holds
        return True

    def release(self, job_id: str, token: str, front: bool = True) -> bool:
        """Give a lease back (shutdown): the job returns to the front of the queue.

        ``front`` False: to its back (a job that could not be prepared must not be the next
        one again and again).
        """
        lease = self.leases.get(job_id)
        if lease is None or token != lease.token:
            return False
        self._drop(job_id)
        if front:
            self.queue.insert(0, job_id)
        else:
            self.queue.append(job_id)
        self._queued.add(job_id)
        return True

    def complete(self, job_id: str, token: str) -> Completion:
        """Return ACCEPTED for a job's first result to arrive, else why it does not count.

        A late result of an expired lease still counts, once.
        """
        if not self.key.verify(job_id, token):
            return Completion.FORGED
        if job_id in self.done:
            return Completion.DUPLICATE
        if job_id not in self.leases and job_id not in self._queued:
            return Completion.UNKNOWN
        if job_id in self.leases:
            self._drop(job_id)
        if job_id in self._queued:
            self._dequeue(job_id)
        self.done.add(job_id)
        return Completion.ACCEPTED

    def expire(self) -> list[Lease]:
        now = self.clock()
        if not self._due < now:  # no deadline has passed (deadlines only move later)
            return []
        expired = [lease for lease in self.leases.values() if lease.deadline < now]
        for lease in expired:
            self._drop(lease.job_id)
            self.queue.append(lease.job_id)
            self._queued.add(lease.job_id)
        self._due = min((lease.deadline for lease in self.leases.values()), default=float("inf"))
        return expired

    def holders(self) -> dict[str, str]:
        """{job id: its holder's token nonce} of the claimed leases (the manager's status)."""
        return {job_id: nonce(lease.token) for job_id, lease in self.leases.items()
                if lease.claimed}

    @property
    def idle(self) -> bool:
        return not self.queue and not self.leases
