"""The trainer worker's decisions (pool.py's WorkerPlan) on a clock of the test's own, no DDS."""
import pytest

from codesign_ros.leases import LeaseKey, nonce
from codesign_ros.pool import REQUEST_TIMEOUT_S, SETTLE_S, STATUS_FRESH_S, LeaseOutcome, WorkerPlan


class Clock:
    def __init__(self):
        self.t = 1000.0

    def __call__(self):
        return self.t


KEY = LeaseKey.random()


def status(queued=0, finished=False, holders=None, run_id=KEY.run_id):
    return {"run_id": run_id, "queued": [f"q{i}" for i in range(queued)],
            "finished": finished, "holders": holders or {}}


def job(job_id="0-1", token=None, run_id=KEY.run_id):
    return {"job_id": job_id, "run_id": run_id, "lease_token": token or KEY.mint(job_id),
            "init_sha256": None}


def plan_with(*labels, clock=None, **kw):
    plan = WorkerPlan("w1", clock or Clock(), lambda: 0.0, **kw)
    for label in labels:
        plan.add_run(label)
    return plan


def round_of(plan):
    plan.start_round()
    return list(plan.round)


def test_a_pool_asks_the_run_with_most_queued_first_and_ties_round_robin():
    plan = plan_with("/a", "/b", "/c")
    assert round_of(plan) == []  # no run has said what it has: none is asked
    plan.hear("/a", status(1))
    plan.hear("/b", status(3))
    plan.hear("/c", status(1, run_id="c" * 32))
    assert round_of(plan) == ["/b", "/a", "/c"]
    assert plan.next_call() == "/b" and plan.answered(None) is None  # refused: the next
    assert plan.next_call(ready=lambda label: label != "/a") == "/c"  # /a's service not ready
    assert plan.answered(job()) is not None and plan.round == []
    plan.end(LeaseOutcome.RESULT)
    # /c served last: among the equal ones, the one after it goes first
    plan.hear("/b", status(1))
    assert round_of(plan) == ["/a", "/b", "/c"]


def test_a_finished_run_is_not_asked_again_and_a_silent_one_until_it_speaks():
    clock = Clock()
    plan = plan_with("/a", "/b", clock=clock)
    plan.hear("/a", status(2))
    plan.hear("/b", status(1))
    plan.hear("/a", status(0, finished=True))  # its next status, a second on
    assert round_of(plan) == ["/b"]  # at the first poll after it
    # /b's manager is killed: no status from it any more
    clock.t += STATUS_FRESH_S - 0.1
    assert round_of(plan) == ["/b"]
    clock.t += 0.2
    assert round_of(plan) == []
    plan.hear("/b", status(1))  # started again: asked again at once
    assert round_of(plan) == ["/b"]


def test_a_worker_of_its_own_namespace_asks_whatever_the_status_says():
    plan = plan_with("/", pool=False)
    assert round_of(plan) == ["/"]
    plan.hear("/", status(0, finished=True))
    assert round_of(plan) == ["/"]


def test_a_call_is_given_up_when_its_run_falls_silent_or_after_the_request_timeout():
    clock = Clock()
    plan = plan_with("/a", "/b", clock=clock)
    plan.hear("/a", status(1))
    plan.start_round()
    assert plan.next_call() == "/a" and not plan.idle()
    # the manager dies mid-call: the call is given up once its status is stale, not later
    clock.t += STATUS_FRESH_S + 0.01
    assert plan.call_overdue()
    plan.give_up_call()
    assert plan.idle() and round_of(plan) == []
    # a manager alive but not answering: the request timeout
    plan.hear("/b", status(1))
    plan.start_round()
    assert plan.next_call() == "/b"
    for _ in range(int(REQUEST_TIMEOUT_S)):
        clock.t += 1.0
        plan.hear("/b", status(1))
        assert not plan.call_overdue()
    clock.t += 0.5
    assert plan.call_overdue()


def test_a_job_answering_a_call_given_up_on_is_taken_only_by_an_idle_worker():
    # a manager busy making a generation falls silent and then answers: its job is held for
    # this worker until the claim timeout, so the worker takes it if it is free, or the node
    # gives it back at once (None)
    clock = Clock()
    plan = plan_with("/a", "/b", clock=clock)
    plan.hear("/a", status(1))
    plan.hear("/b", status(1))
    plan.start_round()
    assert plan.next_call() == "/a"
    clock.t += STATUS_FRESH_S + 0.01
    assert plan.call_overdue()
    plan.give_up_call()
    plan.hear("/b", status(1))
    plan.start_round()
    assert plan.next_call() == "/b"       # asking another run: the late job goes back
    assert plan.late_answer("/a", job("0-1")) is None and plan.request == "/b"
    lease = plan.answered(job("0-2"))
    assert lease.run == "/b"
    assert plan.late_answer("/a", job("0-3")) is None and plan.lease is lease  # busy
    plan.end(LeaseOutcome.RESULT)
    assert plan.late_answer("/gone", job("0-4")) is None  # a run not served
    late = plan.late_answer("/a", job("0-5"))  # idle: taken, as an answer is
    assert late.run == "/a" and late.job_id == "0-5" and plan.lease is late
    assert plan.request is None and not plan.idle()


def test_the_lease_is_lost_only_when_its_runs_status_names_another_holder():
    clock = Clock()
    plan = plan_with("/a", clock=clock)
    plan.hear("/a", status(1))
    plan.start_round()
    plan.next_call()
    mine = KEY.mint("0-1")
    lease = plan.answered(job("0-1", mine))
    assert lease.token == mine and plan.lost() is None
    other = nonce(KEY.mint("0-1"))
    clock.t += SETTLE_S / 2
    plan.hear("/a", status(0, holders={"0-1": other}))  # may predate the answer: not yet
    assert plan.lost() is None
    clock.t += SETTLE_S
    plan.hear("/a", status(0, holders={"0-1": nonce(mine)}))
    assert plan.lost() is None
    plan.hear("/a", status(0, holders={}))  # claimed by nobody (expired, or not heard yet)
    assert plan.lost() is None
    plan.hear("/a", status(0, holders={"0-1": other}, run_id="d" * 32))  # another run's
    assert plan.lost() is None
    plan.hear("/a", status(0, holders={"0-1": other}))
    assert "another holder of job 0-1" in plan.lost()
    assert plan.end(LeaseOutcome.LOST)["outcome"] == "lost" and plan.lease is None and plan.idle()


def test_busy_time_is_counted_per_lease_and_a_failure_pauses_asking():
    clock = Clock()
    plan = WorkerPlan("w1", clock, lambda: 5000.0 + clock.t - 1000.0, retry_after_s=5.0)
    plan.add_run("/a")
    plan.hear("/a", status(2))
    plan.start_round()
    plan.next_call()
    plan.answered(job("0-1"))
    clock.t += 30.0
    assert plan.end(LeaseOutcome.RESULT, at=clock.t - 2.0) == {
        "run": "/a", "run_id": KEY.run_id, "job_id": "0-1", "outcome": "result",
        "start": 5000.0, "end": 5028.0, "busy_s": 28.0}
    plan.hear("/a", status(1))
    plan.start_round()
    assert plan.next_call() == "/a"
    assert plan.answered(job("0-2")).job_id == "0-2"
    clock.t += 10.0
    plan.end(LeaseOutcome.FAILED)
    assert not plan.idle()
    clock.t += 5.0
    assert plan.idle()
    stats = plan.stats()
    assert stats["jobs_served"] == 1 and stats["jobs_by_run"] == {"/a": 1}
    assert stats["busy_s"] == 38.0 and stats["alive_s"] == 45.0 and stats["runs"] == ["/a"]
    assert [j["outcome"] for j in stats["jobs"]] == ["result", "failed"]


def test_the_stats_are_due_at_start_after_each_lease_and_every_period():
    clock = Clock()
    plan = plan_with("/a", clock=clock, stats_period_s=5.0)
    plan.hear("/a", status(1))
    due = []
    for _ in range(40):
        clock.t += 0.5
        due.append(plan.stats_due())
    assert [i for i, d in enumerate(due) if d] == [0, 10, 20, 30]
    plan.hear("/a", status(1))
    plan.start_round()
    plan.next_call()
    plan.answered(job())
    plan.end(LeaseOutcome.RESULT)
    assert plan.stats_due() and not plan.stats_due()  # the ended job, at the next poll


def test_auto_forgets_a_run_gone_from_the_graph_and_silent_but_not_one_in_use():
    clock = Clock()
    plan = plan_with("/a", "/b", "/c", clock=clock)
    for label in ("/a", "/b", "/c"):
        plan.hear(label, status(1))
    plan.start_round()
    assert plan.next_call() == "/a"
    plan.answered(job("0-1"))          # the lease is /a's
    plan.start_round()
    assert plan.forgettable(set()) == []  # all three still speak
    clock.t += STATUS_FRESH_S + 1
    assert plan.forgettable({"/c"}) == ["/b"]  # /a holds the lease; /c is in the graph
    plan.forget("/b")
    assert list(plan.runs) == ["/a", "/c"] and "/b" not in plan.round
    assert plan.stats()["runs"] == ["/a", "/b", "/c"]  # it served /b, once


@pytest.mark.parametrize("bad", [{}, [], "x", {"run_id": 3, "queued": [], "finished": False},
                                 {"run_id": "r", "queued": [], "finished": False,
                                  "holders": {"0-1": 2}}])
def test_a_malformed_status_changes_nothing(bad):
    plan = plan_with("/a")
    with pytest.raises(ValueError):
        plan.hear("/a", bad)
    assert plan.runs["/a"].statuses == {}
