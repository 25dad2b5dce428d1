from codesign_ros.leases import LeaseBook


class Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def test_an_expired_lease_goes_back_to_the_queue_and_heartbeats_prevent_it():
    clock = Clock()
    book = LeaseBook(10.0, clock)
    book.add("a")
    book.add("b")
    la = book.lease("w1")
    lb = book.lease("w2")
    assert (la.job_id, lb.job_id) == ("a", "b") and book.lease("w3") is None
    clock.t = 8.0
    assert book.heartbeat("a", "w1")
    assert not book.heartbeat("a", "w2")  # not w2's lease
    clock.t = 12.0  # b expired (deadline 10), a was extended to 18
    assert [lease.job_id for lease in book.expire()] == ["b"]
    again = book.lease("w3")
    assert again.job_id == "b" and again.attempts == 2
    assert "a" in book.leases


def test_results_count_once_even_after_a_re_lease():
    clock = Clock()
    book = LeaseBook(1.0, clock)
    book.add("a")
    book.lease("w1")
    clock.t = 5.0
    book.expire()
    assert book.lease("w2").job_id == "a"  # w1 presumed dead
    assert book.complete("a") == "accepted"  # w1 was only slow: its result counts
    assert book.complete("a") == "duplicate"  # w2's copy does not
    assert book.complete("zzz") == "unknown"
    assert book.idle


def test_a_released_lease_is_next_in_line():
    book = LeaseBook(5.0)
    for j in "abc":
        book.add(j)
    book.lease("w1")
    assert book.release("a", "w1")
    assert book.lease("w2").job_id == "a"
