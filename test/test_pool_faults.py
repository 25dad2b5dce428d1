"""A pool under faults: three runs on one pool of two workers (runs:=auto), real processes.

The faults follow what the runs report, not the clock, as in test_chaos.py:
- /f1's manager is SIGKILLed at its run's second and at its fourth claimed lease, and started
  again each time (it resumes);
- a worker is SIGKILLed in the middle of a job of /f2 (at that lease's second heartbeat: its
  job trains for seconds), and started again;
- /f3 is small and finishes early; its manager stays up (exit_when_done false), so the test can
  count the calls it still gets.
Then every run ends exactly as its single-process run, every robot is accepted once, no worker
idles between jobs longer than the lease timeout while /f2 or /f3 has a job queued (the
killed manager holds nobody up), no call reaches /f3 later than
STOP_ASKING_S after its finished status, and the killed worker's stats file (written every
5 s) survives. The pool's busy fraction is printed.
"""
import json
import re
import signal
import time

import pytest

from codesign_ros.config import load_config
from codesign_ros.evolution import run_codesign
from codesign_ros.pool import pool_stats

SMOKE = "config/smoke.yaml"
LEASE_S = 15.0         # every run's lease timeout: the bound on a job's wait for a worker
STOP_ASKING_S = 3.0    # pool.py: the first round after the finished status (0.5 s polls), loaded
GUARD_S = 400          # a hang guard only


def _configs(tmp_path):
    """(namespace, seed, overrides, config file) of the three runs; /f2's jobs train longer."""
    long_jobs = tmp_path / "long-jobs.yaml"
    text = open(SMOKE).read().replace("num_updates: 2", "num_updates: 12")
    assert text != open(SMOKE).read()
    long_jobs.write_text(text)
    return [("/f1", 0, {}, SMOKE), ("/f2", 1, {}, str(long_jobs)),
            ("/f3", 2, {"robots": 3, "population_size": 3}, SMOKE)]


class Watch:
    """What the test hears of the runs: heartbeats and statuses, by namespace (wall times, as
    in the workers' stats)."""

    def __init__(self, node, namespaces):
        from std_msgs.msg import String

        from codesign_ros.nodes.common import LATCHED, PROGRESS, RELIABLE, STATUS
        self.beats = {ns: [] for ns in namespaces}      # (time, worker, job id, token)
        self.claims = {ns: [] for ns in namespaces}     # (time, worker, job id, token): firsts
        self.tokens: set[str] = set()
        self.statuses = {ns: [] for ns in namespaces}   # (time, status)
        for ns in namespaces:
            node.create_subscription(String, f"{ns}/{PROGRESS}",
                                     lambda m, ns=ns: self._on_beat(ns, m), RELIABLE)
            node.create_subscription(String, f"{ns}/{STATUS}",
                                     lambda m, ns=ns: self._on_status(ns, m), LATCHED)

    def _on_beat(self, ns, msg):
        beat = json.loads(msg.data)
        if beat.get("state") != "training":
            return
        now, key = time.time(), (beat["worker"], beat["job_id"], beat["lease_token"])
        self.beats[ns].append((now, *key))
        if beat["lease_token"] not in self.tokens:
            self.tokens.add(beat["lease_token"])
            self.claims[ns].append((now, *key))

    def _on_status(self, ns, msg):
        now, status = time.time(), json.loads(msg.data)
        self.statuses[ns].append((now, status))

    def waiting(self, namespaces, start, end) -> bool:
        """Whether one of ``namespaces`` had a job queued, unfinished, between the two times: in
        the status in force at ``start`` (the last one heard by then) or in one heard before
        ``end``. Statuses come once a second and most gaps between two jobs are shorter, so the
        statuses heard inside the gap alone would often say nothing of it."""
        for ns in namespaces:
            before = [s for t, s in self.statuses[ns] if t <= start][-1:]
            during = [s for t, s in self.statuses[ns] if start < t <= end]
            if any(s["queued"] and not s["finished"] for s in before + during):
                return True
        return False


@pytest.mark.slow
def test_a_pool_survives_a_killed_manager_a_killed_worker_and_a_run_that_ends(
        system, ros_here, smoke_reference, tmp_path):
    import rclpy
    runs = _configs(tmp_path)
    refs = {}
    for ns, seed, over, config in runs:
        if (seed, over, config) == (0, {}, SMOKE):
            refs[ns] = smoke_reference
        else:
            refs[ns] = tmp_path / f"reference{ns.replace('/', '-')}"
            run_codesign(load_config(config, seed=seed, **over), refs[ns])
    watch = Watch(ros_here, [ns for ns, *_ in runs])
    out = {ns: tmp_path / ns[1:] for ns, *_ in runs}
    lives = {ns: 0 for ns, *_ in runs}

    def start_manager(ns, seed, over, config):
        lives[ns] += 1
        params = [f"config:={config}", f"seed:={seed}", f"output_dir:={out[ns]}", "rerun:=off",
                  f"lease_timeout_s:={LEASE_S}", f"exit_when_done:={str(ns != '/f3').lower()}"]
        params += [f"{k}:={v}" for k, v in over.items()]
        return system.start(f"manager{ns[1:]}.{lives[ns]}", "evolution_manager", *params,
                            remaps=(f"__ns:={ns}",))

    worker_lives = {"w1": 0, "w2": 0}

    def start_worker(name):
        worker_lives[name] += 1
        life = f"{name}.{worker_lives[name]}"
        system.start(life, "trainer_worker", f"worker_name:={name}", "runs:=auto",
                     f"stats_file:={tmp_path / f'{life}-stats.json'}")
        return life

    for run in runs:
        start_manager(*run)
    for ns, *_ in runs:
        system.wait_log(f"manager{ns[1:]}.1", "waiting for trainer workers")
    for name in worker_lives:
        start_worker(name)

    def spin_until(what, cond):
        deadline = time.monotonic() + GUARD_S
        while not cond():
            assert time.monotonic() < deadline, f"{what}: not in {GUARD_S} s"
            rclpy.spin_once(ros_here, timeout_sec=0.05)

    def kill(name):
        proc = system.procs[name]
        assert proc.poll() is None, f"{name} died by itself:\n{system.log(name)[-3000:]}"
        proc.send_signal(signal.SIGKILL)
        proc.wait()

    # the faults, in the order the runs reach them
    killed_worker, killed_job, killed_life = None, None, None
    pending = {"manager at claim 2", "manager at claim 4", "worker mid-job"}
    deadline = time.monotonic() + GUARD_S
    while pending:
        assert time.monotonic() < deadline, f"faults not reached in {GUARD_S} s: {pending}"
        rclpy.spin_once(ros_here, timeout_sec=0.05)
        f1 = len(watch.claims["/f1"])
        for at in (2, 4):
            if f"manager at claim {at}" in pending and f1 >= at:
                kill(f"managerf1.{lives['/f1']}")
                start_manager(*runs[0])
                pending.discard(f"manager at claim {at}")
        if "worker mid-job" in pending:
            by_token = {}
            for _, worker, job_id, token in watch.beats["/f2"]:
                by_token.setdefault(token, []).append((worker, job_id))
            second = [beats[0] for beats in by_token.values() if len(beats) >= 2]
            if second:
                killed_worker, killed_job = second[0]
                killed_life = f"{killed_worker}.{worker_lives[killed_worker]}"
                kill(killed_life)
                pending.discard("worker mid-job")
                start_worker(killed_worker)
        assert all(system.procs[f"manager{ns[1:]}.{lives[ns]}"].poll() in (None, 0)
                   for ns in out), "a manager died by itself"

    # every run ends; /f3's manager stays up, finished, and must not be asked any more
    for ns in ("/f1", "/f2"):
        manager = f"manager{ns[1:]}.{lives[ns]}"
        spin_until(f"{ns} to finish", lambda m=manager: system.procs[m].poll() is not None)
        assert system.procs[manager].returncode == 0, system.log(manager)[-3000:]
    finished = [(t, s) for t, s in watch.statuses["/f3"] if s["finished"]]
    assert finished, "/f3 never finished"
    t_finished = finished[0][0]
    spin_until("a while after /f3 finished",
               lambda: time.time() > t_finished + STOP_ASKING_S + 5)

    def calls(status):
        costs = status["costs_us"]
        return sum(costs.get(k, {}).get("n", 0) for k in ("get_job", "get_job_refused"))

    # a call made by the bound is counted in the next status (one a second)
    at_bound = [calls(s) for t, s in watch.statuses["/f3"]
                if t <= t_finished + STOP_ASKING_S + 1.5]
    latest = calls(watch.statuses["/f3"][-1][1])
    assert latest == at_bound[-1], (f"/f3 was still asked for jobs more than {STOP_ASKING_S} s "
                                    f"after it finished: {at_bound[-1]} -> {latest} calls")
    system.procs[f"managerf3.{lives['/f3']}"].send_signal(signal.SIGINT)
    assert system.procs[f"managerf3.{lives['/f3']}"].wait(timeout=30) == 0

    # the killed worker's stats survived to their last write (at start, at each job's end and
    # every 5 s): every result it sent is in them
    survived = json.loads((tmp_path / f"{killed_life}-stats.json").read_text())
    sent = system.log(killed_life).count(": fitness ")
    assert survived["worker"] == killed_worker and survived["jobs_served"] == sent, survived
    # the workers' last lives stop: their shutdown stats
    finals = []
    for name, n in worker_lives.items():
        proc = system.procs[f"{name}.{n}"]
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=30) == 0, system.log(f"{name}.{n}")
        finals.append(json.loads((tmp_path / f"{name}.{n}-stats.json").read_text()))
    logs = {name: system.log(name) for name in system.procs}
    assert not [name for name, log in logs.items() if "Traceback" in log], \
        [log[-2000:] for log in logs.values() if "Traceback" in log]

    # the worker was killed in the middle of that job: it had started it (of /f2's run) and
    # sent nothing since (one job at a time)
    killed_log = logs[killed_life]
    f2_id = json.loads((out["/f2"] / "run.json").read_text())["run_id"]
    started = re.search(rf"training robot \d+ \(job {re.escape(killed_job)}\) of run {f2_id}",
                        killed_log)
    assert started and ": fitness " not in killed_log[started.end():], killed_log[-2000:]

    for ns, *_ in runs:
        assert (out[ns] / "generations.jsonl").read_text() == \
            (refs[ns] / "generations.jsonl").read_text(), ns
        budget = len(list((refs[ns] / "robots").glob("*.json")))
        assert sorted(int(p.stem) for p in (out[ns] / "robots").glob("*.json")) == \
            list(range(budget)), ns
        manager_logs = "".join(log for name, log in logs.items()
                               if name.startswith(f"manager{ns[1:]}."))
        accepted = re.findall(r"robot (\d+) trained by", manager_logs)
        assert sorted(accepted, key=int) == [str(i) for i in range(budget)], (ns, accepted)
    # the other runs did not wait on the killed manager: no worker stayed idle, between two
    # jobs, longer than their lease timeout while /f2 or /f3 had a job queued
    gaps = []
    for stats in finals + [survived]:
        jobs = sorted(stats["jobs"], key=lambda j: j["start"])
        gaps += [b["start"] - a["end"] for a, b in zip(jobs, jobs[1:])
                 if watch.waiting(("/f2", "/f3"), a["end"], b["start"])]
    assert gaps and max(gaps) <= LEASE_S, gaps
    pool = pool_stats(finals + [survived])
    print(f"\npool of 2 workers, 3 runs, manager /f1 killed twice, {killed_worker} killed in "
          f"job {killed_job} of /f2: busy {pool['busy_fraction']:.1%} of the workers' lives, "
          f"{pool['window_busy_fraction']:.1%} from the first claim to the last result; "
          f"longest a worker was idle while /f2 or /f3 had a job queued: {max(gaps):.1f} s, of "
          f"{len(gaps)} such gaps")




def test_a_job_answering_a_call_given_up_on_is_trained_or_given_back_at_once(
        system, smoke_reference, tmp_path):
    # A manager frozen (SIGSTOP) while its worker asks it for a job: the worker gives the call
    # up after 10 s and asks again at once. Thawed, the manager answers the old call with a job
    # it holds for the worker until the claim timeout (600 s here: a job left waiting would
    # hang the run). The worker takes it if it asks no other call by then, and else gives it
    # back at once (and trains its new call's job): nothing expires either way.
    # The freeze must stay under DDS's participant lease (Fast DDS: 20 s): a participant
    # silent for longer is dropped by the others, with what they had sent it. So it starts at
    # robot 1, the worker's first robot after its warm-up (robot 0 took 9 s under load, where
    # robot 1 took 3), and lasts robot 1's training, the 10 s and half a second.
    out = tmp_path / "run"
    manager = system.start("manager", "evolution_manager", f"config:={SMOKE}",
                           f"output_dir:={out}", "rerun:=off", "claim_timeout_s:=600.0",
                           "lease_timeout_s:=600.0")
    system.wait_log("manager", "waiting for trainer workers")
    system.start("w1", "trainer_worker", "worker_name:=w1")
    system.wait_log("w1", "training robot 1 ")
    manager.send_signal(signal.SIGSTOP)  # the worker's call after this job is not answered
    frozen = time.monotonic()
    try:
        system.wait_log("w1", "gave up the call to /")
        time.sleep(0.5)   # the worker asks again in the poll that gave the call up
    finally:
        manager.send_signal(signal.SIGCONT)
        frozen = time.monotonic() - frozen
    try:
        system.wait_log("w1", ": a late answer")
    except RuntimeError as exc:
        pytest.fail(f"no late answer after a freeze of {frozen:.1f} s (a participant silent "
                    f"past Fast DDS's 20 s lease is dropped, with what was sent to it): {exc}")
    assert manager.wait(timeout=GUARD_S) == 0, system.log("manager")
    log = system.log("w1")
    back, took = log.count(" back: a late answer"), log.count(" of /: a late answer")
    assert back + took == 1, log  # one call was given up: one late answer
    assert (out / "generations.jsonl").read_text() == \
        (smoke_reference / "generations.jsonl").read_text()
    status = json.loads((out / "status.json").read_text())
    assert status["leases"] == {"expired": 0, "released": back}, status
    print(f"\nthe late answer was {'given back' if back else 'taken'} (the manager frozen "
          f"{frozen:.1f} s)")
