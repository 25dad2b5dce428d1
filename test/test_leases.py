import os
import stat

import pytest

from codesign_ros.leases import Completion, LeaseBook, LeaseKey, nonce


class Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def test_an_expired_lease_goes_back_to_the_queue_and_heartbeats_prevent_it():
    clock = Clock()
    book = LeaseBook(10.0, clock, claim_timeout=10.0)
    book.add("a")
    book.add("b")
    la = book.lease("w1")
    lb = book.lease("w2")
    assert (la.job_id, lb.job_id) == ("a", "b") and book.lease("w3") is None
    assert la.token != lb.token
    clock.t = 8.0
    assert book.heartbeat("a", la.token, "w1")
    assert not book.heartbeat("a", lb.token, "w2")  # b's token holds no lease of a
    clock.t = 12.0  # b expired (deadline 10), a was extended to 18
    assert [lease.job_id for lease in book.expire()] == ["b"]
    again = book.lease("w3")
    assert again.job_id == "b" and again.attempts == 2 and again.token != lb.token
    assert "a" in book.leases


def test_a_lease_nobody_claims_expires_early():
    # the answer went to another run's worker, or the worker died at once
    clock = Clock()
    book = LeaseBook(120.0, clock, claim_timeout=15.0)
    book.add("a")
    book.add("b")
    la, _ = book.lease(), book.lease()
    clock.t = 10.0
    assert book.heartbeat("a", la.token, "w1")
    clock.t = 16.0
    assert [lease.job_id for lease in book.expire()] == ["b"]
    assert book.leases["a"].claimed and book.leases["a"].worker == "w1"


def test_an_offered_lease_is_held_for_its_worker_until_its_claim_timeout():
    # no second worker gets a job while the first one's claim may still be on its way
    clock = Clock()
    book = LeaseBook(60.0, clock, claim_timeout=5.0)
    book.add("a")
    first = book.lease("w1").token
    for t in (0.5, 1.5, 4.9):
        clock.t = t
        book.expire()
        assert book.lease("w2") is None, t
    # the answer went nowhere (another run's worker took it, or w1 died at once): the job
    # goes out again once its claim timeout has passed
    clock.t = 5.1
    assert [lease.job_id for lease in book.expire()] == ["a"]
    second = book.lease("w2")
    assert (second.job_id, second.attempts) == ("a", 2) and second.token != first
    assert book.holders() == {}  # offered, claimed by nobody yet


def test_where_managers_share_a_namespace_an_unclaimed_lease_goes_out_again():
    # both managers answer a worker's get_job; it takes the first answer (a refusal is faster
    # than a job), so the other lease is never claimed: with reoffer (the manager sees another
    # manager's status publisher) it goes out again after reoffer_after, not the claim timeout
    clock = Clock()
    book = LeaseBook(60.0, clock, claim_timeout=5.0, reoffer_after=1.0)
    book.add("a")
    lost = book.lease("w1", reoffer=True).token
    clock.t = 0.5
    assert book.lease("w2", reoffer=True) is None  # too soon: w1's claim may be on its way
    clock.t = 1.5
    assert book.lease("w2") is None                  # alone in its namespace: held for w1
    again = book.lease("w2", reoffer=True)
    assert (again.job_id, again.attempts) == ("a", 2) and again.token != lost
    assert book.heartbeat("a", again.token, "w2")
    assert not book.heartbeat("a", lost, "w1")  # the first claim holds it
    assert book.lease("w3", reoffer=True) is None  # a claimed lease is not offered again


def test_the_first_claim_to_arrive_holds_the_lease_and_the_status_names_it():
    clock = Clock()
    book = LeaseBook(60.0, clock, claim_timeout=5.0)
    book.add("a")
    slow = book.lease("w1").token
    clock.t = 6.0
    book.expire()
    fresh = book.lease("w2").token
    # w1's claim comes late, while w2's offer is unclaimed: w1, training since its answer,
    # keeps the job; w2's claim is refused, and the status tells w2 who holds it
    assert book.heartbeat("a", slow, "w1")
    assert not book.heartbeat("a", fresh, "w2")
    assert book.leases["a"].worker == "w1" and book.holders() == {"a": nonce(slow)}
    assert not book.release("a", fresh)  # w2 holds nothing to give back
    assert book.complete("a", slow) is Completion.ACCEPTED and book.holders() == {}
    # a claimed lease is never taken over, not even by an earlier token of the job
    book.add("b")
    old = book.lease("w1").token
    clock.t = 20.0
    book.expire()
    new = book.lease("w2").token
    assert book.heartbeat("b", new, "w2")
    assert not book.heartbeat("b", old, "w1") and book.holders() == {"b": nonce(new)}
    assert book.lease("w3") is None


def test_results_count_once_even_after_a_re_lease():
    clock = Clock()
    book = LeaseBook(1.0, clock)
    book.add("a")
    first = book.lease("w1")
    clock.t = 5.0
    book.expire()
    second = book.lease("w2")
    assert second.job_id == "a"  # w1 presumed dead
    assert book.complete("a", first.token) is Completion.ACCEPTED  # w1 was only slow: it counts
    assert book.complete("a", second.token) is Completion.DUPLICATE  # w2's copy does not
    assert book.complete("zzz", first.token) is Completion.FORGED  # a's token is not zzz's
    assert book.idle


def test_tokens_not_handed_out_by_this_run_are_refused():
    book = LeaseBook(5.0)
    book.add("a")
    lease = book.lease()
    stranger = LeaseKey.random().mint("a")          # another run's token for the same job id
    nonce, _ = lease.token.split(".")
    for bad in (stranger, f"{nonce}.{'0' * 32}", "", "no-dot", None, lease.token + "x"):
        assert not book.heartbeat("a", bad, "mallory")
        assert not book.release("a", bad)
        assert book.complete("a", bad) is Completion.FORGED
    assert book.leases["a"].token == lease.token


def test_a_restarted_manager_recognises_its_leases_and_a_heartbeat_reclaims_the_job(tmp_path):
    clock = Clock()
    before = LeaseBook(30.0, clock, LeaseKey.for_run(tmp_path))
    before.add("a")
    before.add("b")
    lease = before.lease("w1")
    # the manager restarts: a new book with the run's key from its folder, the jobs queued again
    after = LeaseBook(30.0, clock, LeaseKey.for_run(tmp_path))
    after.add("a")
    after.add("b")
    assert after.heartbeat("a", lease.token, "w1")
    assert "a" in after.leases and after.queue == ["b"]
    assert after.lease("w2").job_id == "b"   # a is not leased twice
    assert after.complete("a", lease.token) is Completion.ACCEPTED


def test_the_run_identity_is_made_once_and_its_secret_is_private(tmp_path):
    key = LeaseKey.for_run(tmp_path)
    again = LeaseKey.for_run(tmp_path)
    assert key.run_id == again.run_id and len(key.run_id) == 32
    assert again.verify("j", key.mint("j"))
    assert stat.S_IMODE(os.stat(tmp_path / "lease.key").st_mode) == 0o600
    assert LeaseKey.for_run(tmp_path / "other").run_id != key.run_id
    (tmp_path / "run.json").write_text("{")
    with pytest.raises(ValueError, match="unreadable run identity"):
        LeaseKey.for_run(tmp_path)


def test_a_released_lease_is_next_in_line():
    book = LeaseBook(5.0)
    for j in "abc":
        book.add(j)
    lease = book.lease("w1")
    assert book.release("a", lease.token)
    assert book.lease("w2").job_id == "a"


class _Reference:
    """LeaseBook with plain scans, as it was before its operations were made O(1)."""

    def __init__(self, timeout, clock, key, claim_timeout=5.0, reoffer_after=1.0):
        from codesign_ros.leases import Lease
        self.Lease, self.timeout, self.clock, self.key = Lease, timeout, clock, key
        self.claim_timeout, self.reoffer_after = min(claim_timeout, timeout), reoffer_after
        self.queue, self.leases, self.done, self._attempts = [], {}, set(), {}

    def add(self, job_id):
        if job_id not in self.done and job_id not in self.leases and job_id not in self.queue:
            self.queue.append(job_id)

    def lease(self, worker="?", reoffer=False):
        now = self.clock()
        if not self.queue:
            stale = [lease for lease in self.leases.values()
                     if not lease.claimed and now - lease.offered_at >= self.reoffer_after]
            if not reoffer or not stale:
                return None
            lease = min(stale, key=lambda held: held.offered_at)
            lease.token, lease.worker, lease.offered_at = self.key.mint(lease.job_id), worker, now
            lease.deadline = now + self.claim_timeout
            lease.attempts = self._attempts[lease.job_id] = lease.attempts + 1
            return lease
        job_id = self.queue.pop(0)
        self._attempts[job_id] = self._attempts.get(job_id, 0) + 1
        lease = self.Lease(job_id, worker, now + self.claim_timeout,
                           self._attempts[job_id], self.key.mint(job_id), offered_at=now)
        self.leases[job_id] = lease
        return lease

    def heartbeat(self, job_id, token, worker="?"):
        lease = self.leases.get(job_id)
        if lease is None and job_id in self.queue and self.key.verify(job_id, token):
            self.queue.remove(job_id)
            lease = self.leases[job_id] = self.Lease(job_id, worker, 0.0,
                                                     self._attempts.get(job_id, 0), token)
        if lease is None or (token != lease.token and
                             (lease.claimed or not self.key.verify(job_id, token))):
            return False
        lease.worker, lease.claimed, lease.token = worker, True, token
        lease.deadline = self.clock() + self.timeout
        return True

    def release(self, job_id, token):
        lease = self.leases.get(job_id)
        if lease is None or token != lease.token:
            return False
        del self.leases[job_id]
        self.queue.insert(0, job_id)
        return True

    def complete(self, job_id, token):
        if not self.key.verify(job_id, token):
            return "forged"
        if job_id in self.done:
            return "duplicate"
        if job_id not in self.leases and job_id not in self.queue:
            return "unknown"
        self.leases.pop(job_id, None)
        if job_id in self.queue:
            self.queue.remove(job_id)
        self.done.add(job_id)
        return "accepted"

    def expire(self):
        now = self.clock()
        expired = [lease for lease in self.leases.values() if lease.deadline < now]
        for lease in expired:
            del self.leases[lease.job_id]
            self.queue.append(lease.job_id)
        return expired

    def holders(self):
        return {j: lease.token.split(".")[0] for j, lease in self.leases.items()
                if lease.claimed}


class _CountingKey(LeaseKey):
    """Tokens from a counter: two books minting in the same order get the same tokens."""

    def __init__(self):
        super().__init__("r" * 32, b"s" * 32)
        self.n = 0

    def mint(self, job_id):
        self.n += 1
        nonce = f"{self.n:016x}"
        return f"{nonce}.{self._mac(job_id, nonce)}"


def _state(book):
    return (list(book.queue), sorted(book.done), book.holders(),
            [(j, lease.worker, lease.deadline, lease.attempts, lease.token, lease.claimed,
              lease.offered_at) for j, lease in book.leases.items()])


def test_the_book_does_what_the_plain_scans_did():
    from hypothesis import given, settings
    from hypothesis import strategies as st

    jobs = st.sampled_from(["a", "b", "c", "d"])
    ops = st.lists(st.one_of(
        st.tuples(st.just("add"), jobs),
        st.tuples(st.just("lease"), st.sampled_from("xy"), st.booleans()),
        st.tuples(st.just("beat"), st.integers(0, 30), jobs),
        st.tuples(st.just("release"), st.integers(0, 30), jobs),
        st.tuples(st.just("complete"), st.integers(0, 30), jobs),
        st.tuples(st.just("expire")), st.tuples(st.just("tick"), st.sampled_from([0, 0.5, 1, 4]))),
        max_size=60)

    @settings(max_examples=300, deadline=None, database=None)
    @given(ops)
    def check(ops):
        clock = Clock()
        new = LeaseBook(5.0, clock, key=_CountingKey(), claim_timeout=3.0)
        old = _Reference(5.0, clock, _CountingKey(), claim_timeout=3.0)
        tokens = ["forged.x"]  # every token handed out so far, by index (mod their number)
        for op in ops:
            if op[0] == "tick":
                clock.t += op[1]
                continue
            if op[0] in ("beat", "release", "complete"):
                token = tokens[op[1] % len(tokens)]
                args = (op[2], token, "w") if op[0] == "beat" else (op[2], token)
                name = "heartbeat" if op[0] == "beat" else op[0]
                assert getattr(new, name)(*args) == getattr(old, name)(*args), op
            elif op[0] == "lease":
                a, b = new.lease(op[1], op[2]), old.lease(op[1], op[2])
                assert (a and (a.job_id, a.token)) == (b and (b.job_id, b.token)), op
                if a:
                    tokens.append(a.token)
            elif op[0] == "expire":
                assert [x.job_id for x in new.expire()] == [x.job_id for x in old.expire()]
            else:
                new.add(op[1])
                old.add(op[1])
            assert _state(new) == _state(old), op
    check()


def test_a_job_given_back_unprepared_goes_to_the_back_of_the_queue():
    book = LeaseBook(10.0, Clock())
    for job in "abc":
        book.add(job)
    lease = book.lease()
    assert book.release(lease.job_id, lease.token, front=False)
    assert book.queue == ["b", "c", "a"] and book.lease().job_id == "b"
