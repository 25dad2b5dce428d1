"""replay: plays a rollout recording (MCAP) back on its ROS 2 topics, or shows it in Rerun.

    ros2 run codesign_ros replay FILE.mcap [--rate R] [--loop] [--start S] [--topics T ...]
        [--delay D] [--wait-subscribers N] [--allow-truncated] [--rerun [--save FILE.rrd]]
    python -m codesign_ros replay ...        (the same)

Every recorded topic is republished with its recorded type, message by message in file order,
at the recorded relative timing: a message logged at log time t goes out (t - t0) / R seconds
after playback began, where t0 is the log time of the first message played (``--start S``
skips the first S seconds of log time). The log times of a simulator_bridge recording are
simulated time, so ``--rate 1`` plays a rollout at the simulator's own speed. ``--loop`` starts
over at once after the last message. Messages are published as recorded (their header stamps
untouched), on reliable, volatile topics of history depth 50 (``--depth N``: a subscriber that
lags more than N messages behind on a topic loses the oldest of them). Discovery follows the
environment (ROS_DOMAIN_ID, ROS_AUTOMATIC_DISCOVERY_RANGE).

A missing, corrupt or truncated file ends with exit status 2 and a message naming the file; of
a truncated one (its writer died) it says how much is readable, which ``--allow-truncated``
plays. ``--rerun`` hands the file to ``recording_view.show_recording`` instead of publishing: it
spawns a Rerun viewer, or with ``--save`` writes a .rrd file.
"""
from __future__ import annotations

import argparse
import sys
import time
from collections import Counter
from pathlib import Path

from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

from .common import run_node
from .recording import RecordedMessage, RecordingError, read_recording, recording_metadata

PROG = "replay"
WAIT_POLL_S = 0.05


class ReplayError(Exception):
    """A recording or option replay cannot play; the message says which and why."""


def add_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    parser.add_argument("file", metavar="FILE.mcap", help="a recording (simulator_bridge's, or "
                                                          "any ROS 2 MCAP of installed types)")
    parser.add_argument("--rate", type=float, default=1.0,
                        help="playback speed: 2 plays twice as fast, 0.5 at half speed")
    parser.add_argument("--loop", action="store_true", help="start over after the last message")
    parser.add_argument("--start", type=float, default=0.0, metavar="S",
                        help="skip the first S seconds of the recording (its log time)")
    parser.add_argument("--topics", nargs="+", metavar="TOPIC",
                        help="republish only these topics (default: all)")
    parser.add_argument("--delay", type=float, default=0.5, metavar="D",
                        help="seconds to wait before the first message, so DDS discovery can "
                             "match subscribers already running (default 0.5)")
    parser.add_argument("--wait-subscribers", type=int, default=0, metavar="N",
                        help="before playing, wait until every replayed topic has N "
                             "subscribers")
    parser.add_argument("--depth", type=int, default=50, metavar="N",
                        help="history depth of each republished topic (reliable, keep last): "
                             "a subscriber lagging more than N messages behind loses the "
                             "oldest (default 50)")
    parser.add_argument("--allow-truncated", action="store_true",
                        help="play the readable part of a recording cut short (no footer)")
    parser.add_argument("--rerun", action="store_true",
                        help="show the recording in Rerun (codesign_ros.viz) instead of "
                             "republishing it; --rate, --loop, --start, --topics do not apply")
    parser.add_argument("--save", metavar="FILE.rrd",
                        help="with --rerun: write a .rrd file instead of spawning a viewer")
    return parser


def build_parser() -> argparse.ArgumentParser:
    return add_arguments(argparse.ArgumentParser(
        prog=PROG, description="Play a rollout recording (MCAP) back on its ROS 2 topics."))


def load(path: Path, allow_truncated: bool) -> list[RecordedMessage]:
    """Read the recording's messages, or raise ReplayError saying what is wrong with the file."""
    try:
        return read_recording(path, allow_truncated=allow_truncated)
    except OSError as exc:  # a folder, unreadable, ...
        raise ReplayError(f"{path}: cannot read recording ({exc.strerror or exc})") from exc
    except RecordingError as exc:
        if allow_truncated:
            raise ReplayError(str(exc)) from exc
        try:  # fails the same way unless the fault is a file cut short
            readable = read_recording(path, allow_truncated=True)
        except (RecordingError, OSError):
            raise ReplayError(str(exc)) from exc
        raise ReplayError(f"{exc}\n{path}: its readable part: {describe(readable)}; "
                          f"replay it with --allow-truncated") from exc


def describe(messages: list[RecordedMessage]) -> str:
    if not messages:
        return "no complete messages"
    topics = Counter(m.topic for m in messages)
    span = (messages[-1].log_time_ns - messages[0].log_time_ns) * 1e-9
    return (f"{len(messages)} messages on {len(topics)} topics over {span:.3f} s of log time "
            f"({', '.join(f'{t} x{n}' for t, n in sorted(topics.items()))})")


def schedule(messages: list[RecordedMessage], opts) -> list[tuple[float, RecordedMessage]]:
    """(seconds after playback start, message) of everything to play, in file order."""
    if not (opts.rate > 0 and opts.rate < float("inf")):
        raise ReplayError(f"--rate must be a positive number, got {opts.rate}")
    if not opts.depth >= 1:
        raise ReplayError(f"--depth must be >= 1, got {opts.depth}")
    if not opts.start >= 0:
        raise ReplayError(f"--start must be >= 0 s, got {opts.start}")
    if not messages:
        raise ReplayError(f"{opts.file}: the recording holds no messages")
    if opts.topics:
        known = {m.topic for m in messages}
        unknown = sorted(set(opts.topics) - known)
        if unknown:
            raise ReplayError(f"{opts.file}: no topic {', '.join(unknown)} in the recording; it "
                              f"has {', '.join(sorted(known))}")
        messages = [m for m in messages if m.topic in set(opts.topics)]
    first = min(m.log_time_ns for m in messages)
    begin = first + round(opts.start * 1e9)
    # sorted() is stable: messages logged at the same time keep the order they were written in
    kept = sorted((m for m in messages if m.log_time_ns >= begin), key=lambda m: m.log_time_ns)
    if not kept:
        span = (max(m.log_time_ns for m in messages) - first) * 1e-9
        raise ReplayError(f"{opts.file}: --start {opts.start} s is past the recording's end "
                          f"({span:.3f} s)")
    t0 = kept[0].log_time_ns
    return [((m.log_time_ns - t0) * 1e-9 / opts.rate, m) for m in kept]


class Replay(Node):
    """Publishes a schedule of recorded messages, each when its time comes.

    One timer, re-armed after every batch for the time left to the next message, so messages
    go out on time without polling.
    """

    def __init__(self, plan: list[tuple[float, RecordedMessage]], opts):
        super().__init__("replay")
        self.finished, self.exit_code = False, 0
        self.plan, self.opts = plan, opts
        self.pubs = {}
        qos = QoSProfile(depth=opts.depth, reliability=ReliabilityPolicy.RELIABLE,
                         history=HistoryPolicy.KEEP_LAST)
        for _, m in plan:
            if m.topic not in self.pubs:
                self.pubs[m.topic] = self.create_publisher(type(m.message), m.topic, qos)
        self.index, self.loops, self.sent = 0, 0, 0
        self.waiting_since = time.monotonic()
        self.started: float | None = None
        self.played_s = 0.0  # wall time of the last complete pass
        if opts.wait_subscribers > 0:
            self.get_logger().info(f"waiting for {opts.wait_subscribers} subscriber(s) on each "
                                   f"of {', '.join(self.pubs)}")
        self.timer = self.create_timer(WAIT_POLL_S, self.on_timer)

    def _ready(self) -> bool:
        if time.monotonic() - self.waiting_since < self.opts.delay:
            return False
        need = self.opts.wait_subscribers
        return all(p.get_subscription_count() >= need for p in self.pubs.values())

    def on_timer(self) -> None:
        if self.started is None:
            if not self._ready():
                return
            self.started = time.monotonic()
            self.get_logger().info(f"playing {self.opts.file} at rate {self.opts.rate}")
        elapsed = time.monotonic() - self.started
        while self.index < len(self.plan) and self.plan[self.index][0] <= elapsed:
            _, m = self.plan[self.index]
            self.pubs[m.topic].publish(m.message)
            self.index += 1
            self.sent += 1
        if self.index == len(self.plan):
            self.loops += 1
            self.played_s = time.monotonic() - self.started
            if not self.opts.loop:
                self.timer.cancel()
                self.finished = True
                return
            self.index, self.started = 0, time.monotonic()
            elapsed = 0.0
        wait = max(self.plan[self.index][0] - elapsed, 1e-6)
        self.timer.timer_period_ns = int(wait * 1e9)
        self.timer.reset()  # next call: now + wait

    def close(self) -> None:
        passes = f"{self.loops} complete pass{'es' if self.loops != 1 else ''}"
        if self.loops:
            passes += (f", the last in {self.played_s:.3f} s for {self.plan[-1][0]:.3f} s "
                       f"of recorded timing")
        self.get_logger().info(f"replay of {self.opts.file} ended: {self.sent} messages sent "
                               f"({passes})")


def _show_in_rerun(path: Path, opts) -> int:
    try:
        from .recording_view import show_recording
    except ImportError as exc:
        raise ReplayError(f"--rerun needs codesign_ros.nodes.recording_view, which cannot be "
                          f"imported here ({exc}); replay {path} without --rerun to "
                          f"republish it on ROS topics") from exc
    try:
        show_recording(str(path), spawn=opts.save is None, save=opts.save)
    except RecordingError as exc:
        raise ReplayError(str(exc)) from exc
    return 0


def run(argv: list[str]) -> int:
    """``argv`` as sys.argv (program name first, ROS arguments anywhere after --ros-args)."""
    from rclpy.utilities import remove_ros_args
    opts = build_parser().parse_args(remove_ros_args(argv)[1:])
    path = Path(opts.file)
    try:
        messages = load(path, opts.allow_truncated)
        if opts.rerun:
            return _show_in_rerun(path, opts)
        if opts.save:
            raise ReplayError("--save goes with --rerun")
        if opts.wait_subscribers < 0 or not opts.delay >= 0:
            raise ReplayError("--wait-subscribers and --delay must be >= 0")
        plan = schedule(messages, opts)
    except ReplayError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr, flush=True)
        return 2
    try:
        meta = recording_metadata(path)
    except RecordingError:
        meta = {}
    about = ", ".join(f"{k} {meta[k]}" for k in ("task", "method", "robot_id", "generation")
                      if meta.get(k))
    about = f" ({about})" if about else ""
    print(f"{PROG}: {path}{about}: {describe([m for _, m in plan])}, "
          f"{plan[-1][0]:.3f} s at rate {opts.rate}", flush=True)
    return run_node(lambda: Replay(plan, opts), argv)


def main(args=None):
    raise SystemExit(run(list(sys.argv if args is None else args)))


if __name__ == "__main__":
    main()
