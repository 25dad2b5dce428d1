import os
import stat

import pytest

from codesign_ros.leases import LeaseBook, LeaseKey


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


def test_an_unclaimed_lease_is_offered_again_and_the_first_claim_holds_it():
    # two runs' managers in one namespace both answer a worker's get_job call; the worker takes
    # one answer, so the other manager's lease is never claimed: it must not sit idle
    clock = Clock()
    book = LeaseBook(60.0, clock, claim_timeout=15.0, reoffer_after=1.0)
    book.add("a")
    lost = book.lease("w1").token
    clock.t = 0.5
    assert book.lease("w2") is None  # too soon: w1's claim may still be on its way
    clock.t = 1.5
    again = book.lease("w2")
    taken = again.token
    assert (again.job_id, again.attempts) == ("a", 2) and taken != lost
    assert book.heartbeat("a", taken, "w2")
    assert not book.heartbeat("a", lost, "w1")  # the first claim holds the lease
    clock.t = 3.0
    assert book.lease("w3") is None  # a claimed lease is not offered again
    assert book.complete("a", taken) == "accepted"
    # a slow claim of the first offer still wins when it arrives first
    book.add("b")
    first = book.lease("w1").token
    clock.t = 5.0
    second = book.lease("w2").token
    assert book.heartbeat("b", first, "w1") and not book.heartbeat("b", second, "w2")
    assert book.leases["b"].worker == "w1"


def test_results_count_once_even_after_a_re_lease():
    clock = Clock()
    book = LeaseBook(1.0, clock)
    book.add("a")
    first = book.lease("w1")
    clock.t = 5.0
    book.expire()
    second = book.lease("w2")
    assert second.job_id == "a"  # w1 presumed dead
    assert book.complete("a", first.token) == "accepted"  # w1 was only slow: its result counts
    assert book.complete("a", second.token) == "duplicate"  # w2's copy does not
    assert book.complete("zzz", first.token) == "forged"  # a's token is not zzz's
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
        assert book.complete("a", bad) == "forged"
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
    assert after.complete("a", lease.token) == "accepted"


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
