"""The run cache's integrity: a per-run lock that the running LIGGGHTS holds too, records carrying a
checksum of themselves and of their run's files, and a quarantine for the ones that fail it.

A record without checksums (written before they existed, e.g. recorded test data) is trusted as before.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import os
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

from calib.jsonsafe import plain

RECORD = "result.json"
QUARANTINE = "_quarantine"


@contextlib.contextmanager
def run_lock(path: Path) -> Iterator[int]:
    """Hold the exclusive lock `path` (flock) and yield its descriptor: a LIGGGHTS process started with
    it (pass_fds) keeps the lock while it lives, so no one deletes the folder of a run still alive."""
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield fd
    finally:
        os.close(fd)  # the lock goes with the last descriptor, ours or a child's


def _sha(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()[:16]


def file_sums(folder: Path) -> dict[str, str]:
    """Checksum of every file of a run folder except the record itself and hidden temporaries."""
    return {
        p.name: _sha(p)
        for p in sorted(Path(folder).iterdir())
        if p.is_file() and p.name != RECORD and not p.name.startswith(".")
    }


def _digest(record: dict) -> str:
    body = {k: v for k, v in record.items() if k != "digest"}
    return hashlib.sha256(json.dumps(body, sort_keys=True, allow_nan=True).encode()).hexdigest()[:16]


def write_record(folder: Path, data: dict) -> None:
    """Write `folder/result.json` atomically with the checksums of the folder's files and of itself."""
    rec = plain(data, finite_only=False)
    rec["files"] = file_sums(folder)
    rec["digest"] = _digest(rec)
    tmp = Path(folder) / f".{RECORD}.{uuid.uuid4().hex}.tmp"
    tmp.write_text(json.dumps(rec, indent=1, allow_nan=True))
    os.replace(tmp, Path(folder) / RECORD)


def read_record(folder: Path) -> tuple[dict | None, str]:
    """(the record of a run folder, "") or (None, what is wrong with it); (None, "") when there is none."""
    path = Path(folder) / RECORD
    try:
        rec = json.loads(path.read_text())
    except FileNotFoundError:
        return None, ""
    except (OSError, UnicodeDecodeError, ValueError) as err:
        return None, f"{RECORD} is unreadable ({type(err).__name__}: {str(err)[:80]})"
    if not isinstance(rec, dict) or not {"key", "status"} <= set(rec):
        return None, f"{RECORD} is not a run record"
    if "digest" in rec and rec["digest"] != _digest(rec):
        return None, f"{RECORD} does not match its checksum"
    for name, want in (rec.get("files") or {}).items():
        p = Path(folder) / name
        if not p.is_file():
            return None, f"{name} is missing"
        if _sha(p) != want:
            return None, f"{name} does not match its checksum"
    return rec, ""


def set_aside(folder: Path, problem: str) -> tuple[Path, str]:
    """Move a run folder that failed its checks into `<runs>/_quarantine/` (never deleted); returns the
    new path and the one line that says so."""
    folder = Path(folder)
    dest_dir = folder.parent / QUARANTINE
    dest_dir.mkdir(exist_ok=True)
    dest = dest_dir / f"{folder.name}-{time.strftime('%Y%m%dT%H%M%S')}-{uuid.uuid4().hex[:4]}"
    os.replace(folder, dest)
    return dest, f"cached run {folder}: {problem}; set aside to {dest} and run again"
