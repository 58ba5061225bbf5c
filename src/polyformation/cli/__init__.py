"""The ``polyform`` command line. Its commands parse their options, call the library and print:
``simulate`` (``estimate``, ``stability``, ``run``), ``fleet`` (``robot``, ``swarm``, ``fly``)
and ``studies`` (``reproduce``, ``robustness``, ``compare``, ``animate``, ``view``, ``bench``,
``sweep``, ``version``); ``common`` holds what they share (the application, shared options,
progress displays, input checks) and ``printing`` how results are printed.

Human-readable output by default; ``--json`` prints exactly one JSON object on stdout. Every
error is one line on stderr and exit code 2 (130 on Ctrl-C); a former name that still works
gives one notice line.
"""

from __future__ import annotations

import signal
import sys
import warnings
from contextlib import contextmanager

import typer

from ..errors import PolyformError
from ..interrupts import held_while_compiling
from ..io.files import MADE_FOLDERS, remove_empty_made
from .common import _PLUGIN_ERROR, _one_line

# each module adds its commands to the application, in the order of polyform --help
from . import simulate  # noqa: F401,E402
from . import fleet  # noqa: F401,E402
from . import studies  # noqa: F401,E402
from .common import app  # noqa: F401
from .printing import bench_table, speed_ratio  # noqa: F401


def _kinds(exc: BaseException) -> set[str]:
    """Class names in an exception's hierarchy (typer may ship click under another module)."""
    return {c.__name__ for c in type(exc).__mro__}


def _interrupted(exc: BaseException) -> bool:
    """Whether a KeyboardInterrupt is among an exception's causes."""
    seen = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, KeyboardInterrupt):
            return True
        seen.add(id(exc))
        exc = exc.__cause__ or exc.__context__
    return False


@contextmanager
def _notices_as_lines():
    """A former name's notice (``registry.notice``, a ``FutureWarning``) as one line on
    stderr, once per command."""
    seen: set[str] = set()
    others = warnings.showwarning

    def show(message, category, filename, lineno, file=None, line=None):
        if not issubclass(category, FutureWarning):  # another library's: as Python shows it
            return others(message, category, filename, lineno, file, line)
        text = str(message)
        if text not in seen:
            seen.add(text)
            sys.stderr.write(f"polyform: notice: {text}\n")

    with warnings.catch_warnings():
        warnings.simplefilter("always", FutureWarning)
        warnings.showwarning = show
        yield


def main(argv=None) -> int:
    """Entry point of the ``polyform`` script: one line on stderr and exit 2 for bad input."""
    MADE_FOLDERS.clear()
    rc = 1
    try:
        with held_while_compiling(signal.SIGINT), _notices_as_lines():
            rc = _main(argv)  # (Ctrl-C while numba compiles is raised after the compile)
        return rc
    finally:
        if rc != 0:  # a failed or interrupted command leaves no empty output folder behind
            remove_empty_made()
        MADE_FOLDERS.clear()


#: Options whose value may be left out (typer has no such options): ``--live`` alone serves on
#: 127.0.0.1:8765, ``--ros2`` alone under ``/polyform``.
OPTIONAL_VALUES = {"--live": "127.0.0.1:8765", "--ros2": "/polyform", "--router": "start"}


def _optional_values(argv: list[str]) -> list[str]:
    """``argv`` with each of ``OPTIONAL_VALUES`` given its default where no value follows it
    (it is last, or an option comes next).

    Examples
    --------
    >>> _optional_values(["run", "t7", "--live", "-q"])
    ['run', 't7', '--live=127.0.0.1:8765', '-q']
    >>> _optional_values(["swarm", "--ros2", "/lab", "--ros2"])
    ['swarm', '--ros2', '/lab', '--ros2=/polyform']
    """
    out = list(argv)
    for i, a in enumerate(out):
        if a in OPTIONAL_VALUES and (i + 1 == len(out) or out[i + 1].startswith("-")):
            out[i] = f"{a}={OPTIONAL_VALUES[a]}"
    return out


def _main(argv) -> int:
    command = typer.main.get_command(app)
    try:
        if _PLUGIN_ERROR is not None:
            raise _PLUGIN_ERROR
        argv = _optional_values(sys.argv[1:] if argv is None else list(argv))
        rv = command.main(args=argv, prog_name="polyform", standalone_mode=False)
    except PolyformError as e:
        sys.stderr.write(f"polyform: error: {_one_line(e)}\n")
        return 2
    except KeyboardInterrupt:
        sys.stderr.write("polyform: interrupted\n")
        return 130
    except MemoryError:
        sys.stderr.write("polyform: error: not enough memory for this run (fewer robots, "
                         "steps or a sparser recording)\n")
        return 2
    except Exception as e:
        if _interrupted(e):  # Ctrl-C inside a library (numba turns it into SystemError)
            sys.stderr.write("polyform: interrupted\n")
            return 130
        kinds = _kinds(e)
        if "Exit" in kinds:
            return int(getattr(e, "exit_code", 0) or 0)
        if "NoArgsIsHelpError" in kinds:
            sys.stdout.write(e.ctx.get_help() + "\n")
            return 0
        if "ClickException" in kinds:
            msg = _one_line(" ".join(e.format_message().split()))
            sys.stderr.write(f"polyform: error: {msg} (see polyform --help)\n")
            return 2
        if "Abort" in kinds:
            sys.stderr.write("polyform: interrupted\n")
            return 130
        raise
    if rv == 130:  # typer turns Ctrl-C into Exit(130), which click returns
        sys.stderr.write("polyform: interrupted\n")
    return rv if isinstance(rv, int) else 0
