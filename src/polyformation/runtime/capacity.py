"""What a swarm of robot processes needs of this machine, checked before anything starts:
open files in the launcher and memory for every process."""

from __future__ import annotations

import sys
from pathlib import Path

from ..errors import InputError

__all__ = ["check_capacity", "available_memory", "open_files_limit"]


#: Memory of one robot process: its largest proportional set size over a run, 94.4 to 94.9 MB
#: measured for triangle-7's 7 processes (RSS 189 MB; ``python benchmarks/bench_swarm.py
#: --memory`` measures it).
ROBOT_PROCESS_MB = 95
#: Open files the launcher holds per robot process (a port probed at start, then the robot's
#: Zenoh link), besides its own.
LAUNCHER_FILES_PER_ROBOT, LAUNCHER_FILES = 2, 64


def available_memory() -> tuple[int, str]:
    """Bytes of memory this process and its children may still take, and what sets it: the
    kernel's ``MemAvailable``, or a cgroup's limit less its use when that is smaller.

    Examples
    --------
    >>> left, what = available_memory()
    >>> left > 0, "memory" in what
    (True, True)
    """
    best, what = None, "this machine's available memory"
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                best = int(line.split()[1]) * 1024
    except OSError:
        pass
    for limit, used in (("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory.current"),
                        ("/sys/fs/cgroup/memory/memory.limit_in_bytes",
                         "/sys/fs/cgroup/memory/memory.usage_in_bytes")):
        try:
            text = Path(limit).read_text().strip()
            if text == "max" or int(text) >= 2**60:
                continue
            left = int(text) - int(Path(used).read_text().strip())
        except (OSError, ValueError):
            continue
        if best is None or left < best:
            best, what = left, f"the memory limit of this process's cgroup ({limit})"
    return (best if best is not None else 2**62), what


def open_files_limit(want: int) -> int:
    """The launcher's limit on open files, raised towards ``want`` (up to the hard limit)
    when it is lower.

    Examples
    --------
    >>> open_files_limit(64) >= 64
    True
    """
    import resource

    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    if soft != resource.RLIM_INFINITY and soft < want:
        new = want if hard == resource.RLIM_INFINITY else min(want, hard)
        try:
            resource.setrlimit(resource.RLIMIT_NOFILE, (new, hard))
            soft = new
        except (ValueError, OSError):
            pass
    return sys.maxsize if soft == resource.RLIM_INFINITY else int(soft)


def check_capacity(processes: int, memory=None, open_files=None) -> None:
    """Refuse, before anything starts, a swarm this machine cannot hold: more robot processes
    than the launcher's open files allow or than the memory left holds
    (``ROBOT_PROCESS_MB`` each). One line naming the limit and what to do instead.

    Examples
    --------
    >>> check_capacity(7)
    >>> check_capacity(300, memory=(4 * 2**30, "a 4 GB limit"))
    Traceback (most recent call last):
    ...
    polyformation.errors.InputError: 300 robot processes need about 27.8 GB (95 MB each, as measured), but a 4 GB limit leaves 4.0 GB: this machine holds at most 43; run fewer robots, or run the whole ring in one process with `polyform run`
    """
    files = LAUNCHER_FILES + LAUNCHER_FILES_PER_ROBOT * processes
    have = open_files_limit(files) if open_files is None else open_files
    if files > have:
        raise InputError(f"{processes} robot processes need about {files} open files in the "
                         f"launcher, but its limit is {have} (ulimit -n); raise the limit, or "
                         "run fewer robots (`polyform run` runs the whole ring in one process)")
    left, what = available_memory() if memory is None else memory
    per = ROBOT_PROCESS_MB * 2**20
    if processes * per > left:
        raise InputError(f"{processes} robot processes need about "
                         f"{processes * per / 2**30:.1f} GB ({ROBOT_PROCESS_MB} MB each, as "
                         f"measured), but {what} leaves {left / 2**30:.1f} GB: this machine "
                         f"holds at most {int(left // per)}; run fewer robots, or run the whole "
                         "ring in one process with `polyform run`")
