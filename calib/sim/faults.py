"""Failures of the machine, not of the model: a run killed from outside, a full disk, a missing program.

Nothing is recorded for them (a cached "crash" would be reused as if the model had failed); the batch
reports them in one line and the next run of the same command retries the pile.
"""

from __future__ import annotations

import ctypes
import errno
import os
import re
import shutil
import signal
import sys
import uuid
from pathlib import Path

from calib.errors import UserError

# Signals a process gets from outside (the out-of-memory killer, kill, a closed terminal, a resource
# limit); a crash of the engine raises its own (SIGSEGV, SIGABRT, SIGFPE, SIGBUS, SIGILL) and is recorded.
EXTERNAL = {
    signal.SIGKILL: "killed by SIGKILL from outside (the out-of-memory killer? see `dmesg`)",
    signal.SIGTERM: "stopped by SIGTERM from outside",
    signal.SIGINT: "stopped by SIGINT from outside",
    signal.SIGHUP: "stopped by SIGHUP (its terminal closed)",
    signal.SIGQUIT: "stopped by SIGQUIT from outside",
    signal.SIGXFSZ: "stopped by SIGXFSZ: a file outgrew the file-size limit (`ulimit -f`)",
    signal.SIGXCPU: "stopped by SIGXCPU: the CPU-time limit (`ulimit -t`) was reached",
}
_MPI_SIGNAL = re.compile(r"exited on signal (\d+)")
# mpirun's words when it cannot start the program (gone, not executable, its interpreter missing)
_NO_PROGRAM = (
    "unable to find the specified executable",
    "was unable to launch the specified application",
    'tried to fork a new process via the "execve" system call but',
    "The specified application failed to start",
)

# Bytes a pile's run folder holds: measured 280 kB for the tiny preset (480 grains) and 540 kB for the
# small one (1860 grains): 190 kB of STLs, deck, screen and log, and 190 B per grain of dumps; twice
# that is asked for before a pile starts.
FOLDER_BASE_B = 190_000
FOLDER_PER_GRAIN_B = 190
SAFETY = 2.0
PROBE_B = 64 * 1024


class MachineError(UserError):
    """The machine stopped a run (killed from outside, disk full, a program missing): one line, nothing
    recorded for the pile; the CLI exits with 75 (EX_TEMPFAIL: run the same command again)."""

    exit_code = 75


class DiskFull(MachineError):
    """No room for a pile: the batch stops; every finished run is kept, nothing started after is."""


def external_signal(rc: int | None, screen: str) -> int | None:
    """The signal that stopped a run from outside, or None: mpirun's 'exited on signal N' line, or a
    negative code (mpirun itself killed). mpirun's own exit codes above 128 (131, 132 when it cannot
    launch) are no signal, so the code alone is not read as one."""
    m = _MPI_SIGNAL.search(screen)
    if m:
        sig = int(m.group(1))
    elif rc is not None and rc < 0:
        sig = -rc
    else:
        return None
    return sig if sig in EXTERNAL else None


def check_finished_process(folder: Path, rc: int | None, pile: str, n_grains: int) -> None:
    """Raise a MachineError when the process in `folder` was stopped by the machine, not the model
    (DiskFull when its folder has no room left: LIGGGHTS itself ignores failed writes)."""
    check_disk(folder.parent, pile, n_grains)
    if rc == 0:
        return
    p = folder / "screen.txt"
    screen = p.read_text(errors="replace") if p.is_file() else ""
    if any(s in screen for s in _NO_PROGRAM):
        raise MachineError(
            f"pile {pile}: mpirun could not start LIGGGHTS (binary missing? see SNOWCAL_LIGGGHTS); "
            "not recorded"
        )
    sig = external_signal(rc, screen)
    if sig is not None:
        raise MachineError(f"pile {pile}: LIGGGHTS was {EXTERNAL[signal.Signals(sig)]}; not recorded")


def pile_bytes(n_grains: int) -> int:
    """Free space asked for before a pile of `n_grains` starts (its run folder, with a margin)."""
    return int(SAFETY * (FOLDER_BASE_B + FOLDER_PER_GRAIN_B * max(int(n_grains), 0)))


def _mb(n: float) -> str:
    return f"{n / 1e6:.2f} MB"


def check_space(folder: Path, n_grains: int, pile: str) -> None:
    """DiskFull before a pile starts when `folder` has less room than the pile needs."""
    if shutil.disk_usage(folder).free < pile_bytes(n_grains):
        raise DiskFull(disk_full_message(folder, pile, n_grains, during=False))


def check_disk(folder: Path, pile: str, n_grains: int) -> None:
    """DiskFull when a small file cannot be written into `folder`."""
    probe = folder / f".probe-{os.getpid()}-{uuid.uuid4().hex[:6]}"
    try:
        with open(probe, "wb") as f:
            f.write(b"\0" * PROBE_B)
            f.flush()
            os.fsync(f.fileno())
    except OSError as err:
        if not is_disk_full(err):
            raise
        raise DiskFull(disk_full_message(folder, pile, n_grains)) from None
    finally:
        probe.unlink(missing_ok=True)


def disk_full_message(folder: Path, pile: str, n_grains: int, during: bool = True) -> str:
    """One line: which folder, how much room there is, how much a pile needs, that nothing was lost."""
    free = shutil.disk_usage(folder).free
    when = "ran out of space while pile {} ran" if during else "has too little space to start pile {}"
    return (
        f"disk full: {folder} {when.format(pile)} ({_mb(free)} free, a pile of {n_grains} grains needs about "
        f"{_mb(pile_bytes(n_grains))}); nothing recorded for it, finished runs are kept; free space and run "
        "the same command again"
    )


def is_disk_full(err: BaseException) -> bool:
    return isinstance(err, OSError) and err.errno in (errno.ENOSPC, errno.EDQUOT)


def missing_program(err: OSError, cmd: str, pile: str) -> MachineError:
    return MachineError(f"pile {pile}: could not start {cmd!r} ({err.strerror}); not recorded")


_PR_SET_PDEATHSIG = 1
_prctl = None
if sys.platform.startswith("linux"):
    try:
        _prctl = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        _prctl = None


def die_with_parent(parent_pid: int):
    """A preexec_fn that has the kernel send SIGTERM to the child when its parent dies (mpirun then stops
    its ranks), so a killed snowcal leaves no LIGGGHTS behind; None where prctl is unavailable."""
    if _prctl is None:
        return None
    prctl = _prctl

    def preexec() -> None:
        prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
        if os.getppid() != parent_pid:  # the parent died before the call: do what the signal would do
            os.kill(os.getpid(), signal.SIGTERM)

    return preexec
