"""Command-line entry: `python -m singularity_monitor <command>` and the console scripts.

Each command lives in singularity_monitor/commands/<name>.py with ``add_arguments(parser)`` and
``run(args) -> int``; this module only dispatches, so `--help` stays fast (commands import their
heavy dependencies inside ``run``). Exit codes: 0 success, 1 a check failed, 2 bad usage or
input (one line on stderr, never a traceback), 130 interrupted.
"""
from __future__ import annotations

import argparse
import importlib
import os
import re
import sys
from collections.abc import Sequence
from typing import NoReturn

from singularity_monitor import interrupt
from singularity_monitor.commands.dependencies import missing_message
from singularity_monitor.errors import SingularityMonitorError, one_line

#: command -> one-line help. The module is singularity_monitor.commands.<command>.
COMMANDS = {
    "analyze": "margins of one configuration of a URDF arm (table or JSON)",
    "describe": "a URDF's links, joints and chains, and a params file to monitor it",
    "monitor": "run the live monitor node (joint_states -> /diagnostics)",
    "tracer": "run the QP IK Lissajous tracer node (PR2 left arm by default)",
    "replay": "recompute margins from a recorded bag: CSV, summary and plots",
    "play": "republish a recorded bag with its QoS and timing",
    "validate": "the paper's Sec. VI on a bag: bottlenecks, offsets and exact margins",
    "demo": "tracer + monitor for one period of the curve, recorded to bags/demo",
    "record": "record topics into a rosbag2 MCAP bag (the monitor's by default)",
    "repair": "finish a bag a killed or size-limited recorder left without its summary",
    "fleet": "replay many bags on a Dask cluster: Parquet dataset, fleet summary and report",
    "warm-up": "compile the margin kernels once (numba's cache), as set-up does",
}
#: commands that start rclpy and accept ROS arguments after --ros-args.
ROS_COMMANDS = {"monitor", "tracer", "play", "demo", "record"}

PACKAGE = "singularity_monitor"
#: the usage name when run as `python -m singularity_monitor`.
MODULE_PROG = f"python -m {PACKAGE}"

class OneLineParser(argparse.ArgumentParser):
    """argparse, but a usage error is one line on stderr (``<prog>: error: <why> (see
    --help)``) and exit 2, not the usage block and the error: the package's promise for
    every bad input. Subparsers are of this class too (argparse makes them so)."""

    def error(self, message: str) -> NoReturn:
        text = " ".join(str(message).split())
        self.exit(2, f"{self.prog}: error: {text} (see --help)\n")


def build_parser(prog: str = MODULE_PROG, console: str | None = None) -> argparse.ArgumentParser:
    """The parser of every command. ``console``: the command a console script runs, which is
    then named ``prog`` alone in its usage and error lines (``ros2 run singularity_monitor
    analyze``, or ``analyze`` from a bin directory) instead of ``<prog> <command>``."""
    parser = OneLineParser(
        prog=prog, description="Singularity margins for serial manipulators (Theorems 1 and 2).")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name, help_text in COMMANDS.items():
        module = importlib.import_module(f"singularity_monitor.commands.{name.replace('-', '_')}")
        cmd = sub.add_parser(name, help=help_text,  # prog=None: argparse's default name
                             description=_doc_pointers((module.__doc__ or help_text).strip()),
                             formatter_class=argparse.RawDescriptionHelpFormatter,
                             prog=prog if name == console else None)
        module.add_arguments(cmd)
        for action in cmd._actions:  # pointers in option help resolve too
            if action.help:
                action.help = _doc_pointers(action.help)
        cmd.set_defaults(_module=module, _parser=cmd)
    return parser


def _doc_pointers(text: str) -> str:
    """"docs/x.md" -> the file's path in the package's share directory (the source checkout,
    or share/singularity_monitor/docs after colcon), so a pointer resolves wherever the
    command runs from. Pointers to files that are not there are left as they are."""
    from singularity_monitor import resources

    share = resources.share_dir()

    def resolve(match: re.Match) -> str:
        path = share / match.group(0)
        return str(path) if path.is_file() else match.group(0)

    return re.sub(r"(?<![\w/.])docs/[\w.-]+\.md", resolve, text)


def invoked_as(argv0: str) -> str:
    """How the user ran the console script named by argv0: `ros2 run singularity_monitor X`
    for ament's lib/singularity_monitor/X (what ros2 run executes), else the script's name."""
    path = os.path.abspath(argv0)
    name = os.path.basename(path)
    if os.path.basename(os.path.dirname(path)) == PACKAGE:
        return f"ros2 run {PACKAGE} {name}"
    return name


#: exit status after the reader of stdout left (``analyze | head -1``): 128 + SIGPIPE, what
#: the shell reports for a Unix tool that SIGPIPE stopped; nothing is printed
EXIT_BROKEN_PIPE = 128 + 13


def main(argv: Sequence[str] | None = None, *, prog: str = MODULE_PROG,
         console: str | None = None) -> int:
    """Run one command; its exit status. Never a traceback: a Ctrl-C before the command's own
    handlers are installed (while the parser's modules import) is exit 130 too.

    The handler is installed before anything heavy imports, because a KeyboardInterrupt raised
    inside a C extension's import comes out as another exception (numpy's import of
    ``datetime`` turns it into an ImportError): the recorded request, not the exception's type,
    says it was a Ctrl-C. SIGTERM as SIGINT: the offline commands stop as on Ctrl-C at the next
    safe point (no partial output file; singularity_monitor/interrupt.py); the ROS commands
    replace both with a stop request (ros/spin.py: bag finalised, exit 0)."""
    interrupt.install()
    try:
        return _main(argv, prog, console)
    except KeyboardInterrupt:
        return 130
    except Exception:
        if interrupt.requested():  # a Ctrl-C that an import turned into another exception
            return 130
        raise
    finally:
        interrupt.restore()


def _main(argv: Sequence[str] | None, prog: str, console: str | None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    ros_args: list[str] = []
    if "--ros-args" in argv:
        k = argv.index("--ros-args")
        argv, ros_args = argv[:k], argv[k:]
    # argparse reads "--positions -0.3,0.2" as two options; bind list values that start with
    # '-' to their option so negative joint positions need no '=' from the user.
    argv = _bind_negative_values(argv, ("--positions",))
    parser = build_parser(prog, console)
    args = parser.parse_args(argv)  # exits 2 with one error line on bad arguments
    if ros_args and args.command not in ROS_COMMANDS:
        args._parser.error("takes no --ros-args")
    args.ros_args = ros_args
    try:
        code = int(args._module.run(args) or 0)
        sys.stdout.flush()  # a full or closed stdout fails here, not at interpreter exit
        return code
    except SingularityMonitorError as exc:  # every deliberate error: one line, exit 2
        _error(args._parser.prog, one_line(exc))
        return 2
    except ModuleNotFoundError as exc:  # a dependency not installed: what to install, exit 2
        if (why := missing_message(exc)) is None:
            raise
        print(f"{args._parser.prog}: error: {why}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # e.g. `analyze | head`: the reader left; say nothing more
        _drop_stdout()
        return EXIT_BROKEN_PIPE
    except OSError as exc:  # stdout on a full device (`> /dev/full`), or another I/O error
        if _stdout_fails():
            _drop_stdout()
        why = exc.strerror or one_line(exc)
        _error(args._parser.prog, f"cannot write {exc.filename}: {why}" if exc.filename
               else f"cannot write the output: {why}")
        return 2


def _error(prog: str, why: str) -> None:
    """The one error line on stderr (a closed stderr is not an error of its own)."""
    try:
        print(f"{prog}: error: {why}", file=sys.stderr)
    except (OSError, ValueError):
        pass


def _stdout_fails() -> bool:
    """Whether flushing what stdout still holds fails (then the interpreter's own flush at
    exit would fail too)."""
    try:
        sys.stdout.flush()
    except (OSError, ValueError):
        return True
    return False


def _drop_stdout() -> None:
    """Point fd 1 at /dev/null, so the interpreter's final flush of what stdout still holds
    succeeds quietly (no "Exception ignored ... BrokenPipeError" and exit 120)."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError):
        pass


def _bind_negative_values(argv: list[str], options: Sequence[str]) -> list[str]:
    """``--positions -0.3,...`` -> ``--positions=-0.3,...``: a value after a list option that
    starts with one '-' (a negative number, ``-inf``, ``-nan``) is that option's value, never
    an option of its own (the parser has no one-dash option but -h)."""
    out: list[str] = []
    k = 0
    while k < len(argv):
        value = argv[k + 1] if k + 1 < len(argv) else ""
        if argv[k] in options and value[:1] == "-" and value[1:2] not in ("-", "") \
                and value not in ("-h",):
            out.append(f"{argv[k]}={value}")
            k += 2
        else:
            out.append(argv[k])
            k += 1
    return out


def _console(command: str) -> int:
    return main([command] + sys.argv[1:], prog=invoked_as(sys.argv[0]), console=command)


def _entry(command: str):
    def entry() -> int:
        return _console(command)

    entry.__name__ = entry.__qualname__ = f"{command}_main"
    entry.__doc__ = f"The `{command}` console script (setup.py's entry points)."
    return entry


# analyze_main, monitor_main, ...: what setup.py's console_scripts name, one per command
for _command in COMMANDS:
    globals()[f"{_command.replace('-', '_')}_main"] = _entry(_command)
