"""The simulator bridge's MCAP recordings of evaluations, one file per evaluated robot.

``gen0003-robot0017.mcap`` holds each step's shown messages (bridge_display) at log time =
simulated time, and the robot's run metadata in the file's metadata record. A recording that
fails is logged and dropped; the evaluation goes on without it.

Files go to the configured ``record_dir``, else to the run folder of the run this bridge serves
(the run id of the manager in its namespace): a robot's header names its run folder and run id,
and the folder is used only when both are that run's. Anything else goes to ./recordings, so no
node on the domain can make the bridge write into an arbitrary folder.
"""
from __future__ import annotations

import contextlib
import json
import os
from collections.abc import Callable
from pathlib import Path

from ..envs import SIM_DT
from .recording import RecordingError, RolloutRecorder

META_KEYS = ("task", "method", "robot_id", "parent", "body", "generation", "fitness",
             "run_seed", "eval_seed", "action_mode")


class EvaluationRecordings:
    """Where and how bridge ``bridge`` records evaluations (``record_dir`` None: see folder)."""

    def __init__(self, bridge: str, record_dir: Path | None, topics: dict[str, str],
                 log: Callable[[str, str], None]):
        self.bridge, self.record_dir, self.topics, self.log = bridge, record_dir, topics, log

    def folder(self, meta: dict, served_run: str | None = None) -> Path:
        """Return record_dir, else the served run's folder's recordings/, else ./recordings."""
        if self.record_dir is not None:
            return self.record_dir
        if not meta.get("run_dir"):
            return Path("recordings")
        run_dir = Path(meta["run_dir"])
        if served_run and meta.get("run_id") == served_run and _run_id(run_dir) == served_run:
            return run_dir / "recordings"  # the manager's run folder, on this machine
        self.log("warning", f"not recording robot {meta.get('robot_id')} into {run_dir}: it is "
                            "not the folder of the run this bridge serves "
                            f"({served_run or 'none seen yet'}); recording to ./recordings")
        return Path("recordings")

    def start(self, meta: dict, seed: int, obs_kind: str,
              served_run: str | None = None) -> RolloutRecorder | None:
        """Open a recorder on a fresh file; None (an error logged) if none can be made."""
        robot_id, generation = int_or_none(meta.get("robot_id")), int_or_none(
            meta.get("generation"))
        stem = ("" if generation is None else f"gen{generation:04d}-") + \
            ("robot-unknown" if robot_id is None else f"robot{robot_id:04d}")
        metadata = {k: str(meta.get(k, "")) for k in META_KEYS}
        metadata.update(seed=str(seed), bridge=self.bridge, obs_kind=obs_kind,
                        sim_dt_s=repr(SIM_DT))
        path, folder = None, self.folder(meta, served_run)
        try:
            folder.mkdir(parents=True, exist_ok=True)
            path = claim(folder, stem)
            return RolloutRecorder(path, metadata)
        except (OSError, RecordingError) as exc:
            if path is not None:  # no empty or headless file left behind (a full disk)
                with contextlib.suppress(OSError):
                    path.unlink()
            self.log("error", f"cannot record robot {robot_id} in {folder}: "
                              f"{exc}; evaluating it without a recording")
            return None

    def write(self, recorder: RolloutRecorder, shown: dict, sim_time: float,
              t: int) -> RolloutRecorder | None:
        """Record one shown step; return the recorder, or None once it failed (closed)."""
        try:
            for leaf, (cls, data) in shown.items():
                recorder.write_serialized(self.topics[leaf], cls, data, sim_time)
            return recorder
        except (OSError, RecordingError, ValueError, TypeError) as exc:
            self.log("error", f"recording {recorder.path} failed at step {t}: "
                              f"{exc}; the evaluation goes on unrecorded")
            with contextlib.suppress(Exception):
                recorder.close()
            return None

    def stop(self, recorder: RolloutRecorder | None) -> Path | None:
        """Finish a recording; return its file, or None if there is none."""
        if recorder is None:
            return None
        try:
            recorder.close()
        except (OSError, RecordingError) as exc:
            self.log("error", f"cannot finish the recording {recorder.path}: {exc}")
            return None
        return recorder.path


def claim(folder: Path, stem: str) -> Path:
    """Create a new file folder/stem.mcap, or stem-2.mcap, ... if taken.

    A name is taken when a robot is evaluated again, or another bridge writes to the same
    folder; the file is created exclusively, so no two writers share one.
    """
    for n in range(1, 10_000):
        path = folder / (f"{stem}.mcap" if n == 1 else f"{stem}-{n}.mcap")
        try:
            os.close(os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644))
        except FileExistsError:
            continue
        return path
    raise OSError(f"{folder}: {stem}.mcap and 9998 numbered variants all exist")


def _run_id(run_dir: Path) -> str | None:
    """Return the run id in ``run_dir``/run.json, or None."""
    try:
        return json.loads((run_dir / "run.json").read_text()).get("run_id")
    except (OSError, ValueError, AttributeError):
        return None


def int_or_none(value):
    try:
        return None if value is None else int(value)
    except ValueError:
        return None
