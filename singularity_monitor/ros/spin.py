"""Spinning a command's node in a private Context until SIGINT or SIGTERM, without a traceback.

The commands use a private rclpy Context, for which rclpy installs no signal handler, so
SIGTERM (``docker stop``, systemd, launch's escalation) would kill the process at once and
leave a bag without its summary and metadata.yaml. :class:`StopRequest` makes SIGINT and
SIGTERM the same *request to stop*: the handler only sets a flag, the command's loop sees it
within one spin period (0.1 s), stops producing, lets the recorder take what was already
published, finalises the bag and exits 0. Nothing is interrupted in the middle of a write.
A third signal while stopping raises KeyboardInterrupt (the way out of a stop that hangs;
like SIGKILL it may leave the bag without its summary).
"""
from __future__ import annotations

import signal
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager

__all__ = ["STOP_SIGNALS", "StopRequest", "check_params_files", "command_session",
           "destroy_quietly", "drain", "init_context", "make_executor", "run_ros_command",
           "settle", "spin_quietly", "spin_while"]

#: The signals that ask a command to stop.
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
SPIN_PERIOD_S = 0.1


class StopRequest:
    """SIGINT/SIGTERM -> a flag (module doc). Use as a context manager around the spinning;
    the previous handlers are restored on exit."""

    def __init__(self, force_after: int = 3):
        self.event = threading.Event()
        self.signal: str | None = None   # name of the first signal received
        self.count = 0
        self.force_after = force_after
        self._previous: dict = {}

    def __enter__(self) -> StopRequest:
        return self.install()

    def __exit__(self, *exc) -> None:
        self.restore()

    def install(self) -> StopRequest:
        if threading.current_thread() is threading.main_thread():
            for sig in STOP_SIGNALS:
                self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def restore(self) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous.clear()

    def is_set(self) -> bool:
        return self.event.is_set()

    def _handle(self, signum, _frame) -> None:
        self.count += 1
        if self.signal is None:
            self.signal = signal.Signals(signum).name
        self.event.set()
        if self.count >= self.force_after:
            raise KeyboardInterrupt


def spin_quietly(node, executor=None, stop: StopRequest | None = None) -> int:
    """Spin ``node`` until a stop request (SIGINT/SIGTERM) or context shutdown; 0 on a clean
    stop, never a traceback."""
    from rclpy.executors import ExternalShutdownException

    if executor is None:
        executor = make_executor(node.context)
    executor.add_node(node)
    try:
        while node.context.ok() and not (stop is not None and stop.is_set()):
            executor.spin_once(timeout_sec=SPIN_PERIOD_S)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        try:
            executor.remove_node(node)
        except Exception:  # noqa: BLE001 - the context may already be gone
            pass
        try:
            node.destroy_node()
        except Exception:  # noqa: BLE001
            pass
        try:
            executor.shutdown(timeout_sec=1.0)
        except Exception:  # noqa: BLE001
            pass
    return 0


def drain(executor, context, done: Callable[[], bool], timeout: float = 2.0) -> bool:
    """Spin until ``done()`` (e.g. every published message is in the bag) or ``timeout`` s."""
    from rclpy.executors import ExternalShutdownException

    deadline = time.monotonic() + timeout
    try:
        while context.ok() and not done() and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.02)
    except ExternalShutdownException:
        pass
    return done()


def settle(executor, context, count: Callable[[], int], quiet_s: float = 0.05,
           timeout: float = 1.0) -> bool:
    """Spin until ``count()`` (e.g. messages recorded) has not changed for ``quiet_s`` s:
    what was queued or in flight at a stop request is taken. False when it still changed
    after ``timeout`` s (publishers still sending)."""
    last = [count(), time.monotonic()]

    def quiet() -> bool:
        n, now = count(), time.monotonic()
        if n != last[0]:
            last[:] = [n, now]
            return False
        return now - last[1] >= quiet_s

    return drain(executor, context, quiet, timeout)


def make_executor(context):
    """The executor the commands spin: rclpy's SingleThreadedExecutor. (rclpy's
    experimental EventsExecutor from the Jazzy wheels dispatches with ``spin_once``, but its
    ``spin()`` on a thread held the GIL at 100 % of a core when tried here, stalling every
    other Python thread, so it is not used; docs/design.md.)"""
    from rclpy.executors import SingleThreadedExecutor

    return SingleThreadedExecutor(context=context)


#: Largest params file read (rcl has no limit of its own).
MAX_PARAMS_FILE_BYTES = 16 * 1024 * 1024


def check_params_files(ros_args: Sequence[str]) -> None:
    """Every ``--params-file FILE`` of ``ros_args`` is a regular file of at most
    MAX_PARAMS_FILE_BYTES holding a YAML mapping without aliases (rcl refuses aliases too);
    ValueError with one line otherwise. (A FIFO would block rcl's parser forever.)"""
    from singularity_monitor.core.files import FileRefused, read_regular_file
    from singularity_monitor.data.bag.metadata import safe_yaml
    from singularity_monitor.errors import BagError

    args = list(ros_args)
    for k, arg in enumerate(args):
        if arg != "--params-file":
            continue
        if k + 1 >= len(args):
            raise ValueError("bad --ros-args: --params-file needs a file name")
        path = args[k + 1]
        try:
            doc = safe_yaml(read_regular_file(path, MAX_PARAMS_FILE_BYTES, "params file"),
                            f"params file {path}")
        except FileRefused as exc:
            raise ValueError(f"bad --ros-args: {exc}") from None
        except BagError as exc:  # safe_yaml's one-line refusal
            raise ValueError(f"bad --ros-args: {exc}") from None
        if not isinstance(doc, dict) or not doc:
            raise ValueError(f"bad --ros-args: params file {path} is not a YAML mapping of node "
                             "names to ros__parameters")


class _CapturedStderr:
    """File descriptor 2 redirected to a temporary file (rcl logs its own ERROR line when it
    refuses an argument; the command then says the same in one line of its own)."""

    def __enter__(self) -> _CapturedStderr:
        import os
        import sys
        import tempfile

        sys.stderr.flush()
        self._tmp = tempfile.TemporaryFile()
        self._saved = os.dup(2)
        os.dup2(self._tmp.fileno(), 2)
        return self

    def __exit__(self, *exc) -> None:
        import os

        os.dup2(self._saved, 2)
        os.close(self._saved)
        self._tmp.seek(0)
        self.text = self._tmp.read().decode("utf-8", "replace")
        self._tmp.close()


def _hint(ros_args: Sequence[str]) -> str | None:
    """What to do instead, when rcl refused a ``-p NAME:=VALUE`` whose value is a URDF or spans
    lines (rcl reads the value as one line of YAML: a real URDF is not one; TIAGo's fails with
    "Couldn't parse parameter override rule" and no hint)."""
    args = list(ros_args)
    for flag, rule in zip(args, args[1:]):
        if flag not in ("-p", "--param") or ":=" not in rule:
            continue
        name, value = rule.split(":=", 1)
        if name == "robot_description" or "\n" in value or value.lstrip().startswith("<"):
            return (f"bad --ros-args: -p {name}:=... holds a multi-line or XML value, which rcl "
                    "cannot read as a parameter override; put the URDF in a params file "
                    "(python -m singularity_monitor describe --urdf FILE --params-out arm.yaml, "
                    "then --params-file arm.yaml) or publish it on the robot_description topic "
                    "(robot_state_publisher)")
    return None


def init_context(argv_name: str, ros_args: Sequence[str]):
    """A private rclpy Context initialised with ``ros_args``. A ``--params-file`` is checked
    first (regular file, size, YAML) and rcl's own log line on a refusal is held back, so a
    bad argument is one line of ours; ValueError with one line on any refusal."""
    import sys

    import rclpy

    check_params_files(ros_args)
    context = rclpy.Context()
    captured = _CapturedStderr()
    try:
        with captured:
            rclpy.init(args=[argv_name] + list(ros_args), context=context)
    except Exception as exc:  # noqa: BLE001 - rcl argument errors
        raise ValueError(_hint(ros_args) or f"bad --ros-args: "
                         f"{str(exc).splitlines()[0] if str(exc) else exc!r}") from None
    if captured.text:  # what rcl said while accepting the arguments (warnings) still shows
        sys.stderr.write(captured.text)
        sys.stderr.flush()
    return context


def run_ros_command(argv_name: str, ros_args: Sequence[str],
                    node_factory: Callable[[object], tuple]) -> int:
    """Init a private Context with ``ros_args``, build ``(node, executor) =
    node_factory(context)``, spin until SIGINT or SIGTERM, shut down; returns 0.

    Bad --ros-args, or a ValueError from the factory (bad parameters), raise ValueError with a
    one-line message after the context is shut down (the command turns it into exit 2).
    """
    import rclpy

    from singularity_monitor.core import kinematics
    from singularity_monitor.data import joint_state_merge

    joint_state_merge.warm_up()
    kinematics.warm_up()  # before the spin: a stop request during a first-run compile is not lost
    context = init_context(argv_name, ros_args)
    try:
        with StopRequest() as stop:
            node, executor = node_factory(context)
            return spin_quietly(node, executor, stop)
    except KeyboardInterrupt:
        return 0
    finally:
        if context.ok():
            rclpy.shutdown(context=context)


@contextmanager
def command_session(argv_name: str, ros_args: Sequence[str]) -> Iterator[tuple]:
    """``(context, stop)`` for a command's nodes: a private Context initialised with
    ``ros_args`` (UsageError with one line when rcl refuses them) and the SIGINT/SIGTERM
    :class:`StopRequest`; the context is shut down at the end, and a third signal while
    stopping (KeyboardInterrupt) ends the session quietly."""
    import rclpy

    from singularity_monitor.errors import UsageError

    try:
        context = init_context(argv_name, ros_args)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    try:
        with StopRequest() as stop:
            yield context, stop
    except KeyboardInterrupt:
        pass
    finally:
        if context.ok():
            rclpy.shutdown(context=context)


def spin_while(executor, context, stop: StopRequest, running: Callable[[], bool]) -> None:
    """Spin until a stop request, a context shutdown or ``running()`` turning False."""
    from rclpy.executors import ExternalShutdownException

    try:
        while context.ok() and not stop.is_set() and running():
            executor.spin_once(timeout_sec=SPIN_PERIOD_S)
    except ExternalShutdownException:
        pass


def destroy_quietly(node) -> None:
    """Destroy a node that may outlive its context (after a signal): never a traceback."""
    if node is None:
        return
    try:
        node.destroy_node()
    except Exception:  # noqa: BLE001 - the context may be gone
        pass
