"""Atomic file writes: a temp file in the same folder, fsync, rename (then fsync the folder)."""
from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path


def atomic_write_bytes(path, data: bytes, private: bool = False, sync_dir: bool = True) -> None:
    """Write ``data`` to ``path`` atomically; ``private``: mode 0600 from the first byte.

    ``sync_dir`` False leaves the folder's fsync (which makes the rename durable) to the next
    write in the same folder that does it: two files written one after the other need one.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)  # mode 0600
    try:
        if not private:  # a result file is the user's to share
            umask = os.umask(0)
            os.umask(umask)
            os.fchmod(fd, 0o666 & ~umask)
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    if not sync_dir:
        return
    dir_fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)


def atomic_write_json(path, obj, sync_dir: bool = True) -> None:
    atomic_write_bytes(path, (json.dumps(obj, indent=1, sort_keys=True) + "\n").encode(),
                       sync_dir=sync_dir)
