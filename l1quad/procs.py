"""Shared command-line plumbing of the three processes: config files, Zenoh options, clean shutdown on signals."""
from __future__ import annotations

import argparse
import atexit
import contextlib
import gc
import json
import signal
import subprocess
import sys
import threading

from l1quad import sched
from l1quad.config import ConfigError, load_toml


def load_config_file(path: str) -> dict:
    """A resolved scenario (JSON) or a TOML file, as a dict; errors name the file."""
    if path.endswith(".json"):
        try:
            with open(path) as fh:
                return json.load(fh)
        except FileNotFoundError:
            raise ConfigError(f"{path}: no such file") from None
        except json.JSONDecodeError as exc:
            raise ConfigError(f"{path}: not valid JSON: {exc}") from None
    return load_toml(path)


def add_zenoh_args(p: argparse.ArgumentParser) -> None:
    """--zenoh-connect/--zenoh-listen/--zenoh-wait/--no-zenoh/--vehicle-id."""
    g = p.add_argument_group("telemetry (Zenoh)")
    g.add_argument("--zenoh-connect", action="append", default=[], metavar="ENDPOINT",
                   help="Zenoh endpoint to connect to, e.g. tcp/127.0.0.1:7447 (a ground station or your zenohd)")
    g.add_argument("--zenoh-listen", action="append", default=[], metavar="ENDPOINT",
                   help="Zenoh endpoint to listen on (default: none)")
    g.add_argument("--zenoh-wait", type=float, default=0.0, metavar="S",
                   help="wait up to S seconds for a telemetry subscriber before starting (so none is lost)")
    g.add_argument("--no-zenoh", action="store_true", help="publish no telemetry")
    g.add_argument("--vehicle-id", default="v1", help="vehicle name in the Zenoh key space (default v1)")


# import name -> the distribution that provides it (pyproject.toml's dependencies)
DEPENDENCIES = {"numpy": "numpy", "scipy": "scipy", "numba": "numba", "pymavlink": "pymavlink",
                "zenoh": "eclipse-zenoh", "pyulog": "pyulog"}


def missing_dependencies(names=tuple(DEPENDENCIES)) -> list[str]:
    """The distributions of `names` that cannot be imported here (checked without importing them)."""
    import importlib.util
    return [DEPENDENCIES.get(n, n) for n in names if importlib.util.find_spec(n) is None]


def require(prog: str, names=tuple(DEPENDENCIES)) -> None:
    """Exit with an error naming the missing packages and how to install them, before anything starts."""
    missing = missing_dependencies(names)
    if missing:
        fail(prog, f"missing Python packages: {', '.join(missing)}. Install the project with `make test` (which "
                   f"bootstraps .venv) or `pip install -e .`, and run the .venv/bin/ commands")
        sys.exit(2)


def startup_done() -> None:
    """End of a process's start-up, whose entry module switched the cyclic GC off before its imports (numpy,
    numba, pymavlink and numba's cache loads allocate many objects and no garbage worth collecting: the
    collections they would trigger are CPU time for nothing): what is alive now is frozen (never scanned again)
    and the GC is back on for the loop."""
    gc.freeze()
    gc.enable()


def skip_exit_collection() -> None:
    """Have the interpreter's exit skip its last cyclic collections over what is alive then (`gc.freeze` at exit):
    they walk every object numba's cache loads made, ~0.5 s between a command's last output and its end. The
    process's memory goes back to the OS all the same; atexit handlers and non-daemon threads run before it."""
    global _EXIT_FREEZE
    if not _EXIT_FREEZE:
        _EXIT_FREEZE = True
        atexit.register(gc.freeze)


_EXIT_FREEZE = False


_BLAS = "scipy.linalg.cython_blas"


def numba_without_blas_probe() -> None:
    """Import numba's array maths (`numba.np.arraymath`) with scipy's BLAS hidden from it, before a process loads its
    first kernel. numba looks for that BLAS when the module is imported (for np.dot and np.linalg inside kernels,
    which ours do not use), and the look imports all of scipy.linalg: 0.13 s of every process's start-up. A kernel
    that used them would fail to compile, saying scipy is required. Afterwards scipy.linalg imports as usual; nothing
    is done when numba's array maths or scipy's BLAS is imported already."""
    if "numba.np.arraymath" in sys.modules or _BLAS in sys.modules:
        return
    sys.modules[_BLAS] = None  # an import of it raises ImportError, before any of scipy.linalg is imported
    try:
        import numba.np.arraymath  # noqa: F401
    finally:
        if sys.modules.get(_BLAS, 0) is None:
            del sys.modules[_BLAS]


@contextlib.contextmanager
def startup():
    """A command's start-up with the cyclic GC off (its imports and numba's cache loads: ~10^5 objects, no garbage;
    ~0.2 s of collections otherwise), then `startup_done` (when the GC was on before)."""
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was_enabled:
            startup_done()


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised as a KeyboardInterrupt (everything that unwinds on Ctrl-C unwinds on it), told apart where
    the exit status differs: a service asked to stop exits 0, Ctrl-C 130."""


def _interrupt_once(signum, frame):
    """Raise KeyboardInterrupt (Terminated for SIGTERM) for the first SIGINT/SIGTERM; ignore both from then on, so
    that the cleanup the first one started (stopping children, flushing logs, closing sessions) is not itself
    interrupted (the second traceback of a double Ctrl-C). Inside `signals_held` it is raised at the block's end."""
    stopping()
    if _HELD[0]:
        _HELD[1] = signum
        return
    raise _interrupt(signum)


def _interrupt(signum) -> KeyboardInterrupt:
    return Terminated() if signum == signal.SIGTERM else KeyboardInterrupt()


_HELD = [0, None]  # the depth of `signals_held` blocks in the main thread, the signal that came inside one


class signals_held:
    """A block in the main thread where SIGINT/SIGTERM wait for its end (`with signals_held():`): foreign code (a
    Zenoh put, a reply), where an exception our handler raised inside the Rust code would be printed as ignored and
    lost, the process running on with the signals ignored (ended only by SIGKILL); or our own bookkeeping that must
    not be cut in half (the simulator link's .tlog records, `sitl.link.SimLink._log`). A signal that came inside is
    raised at the end of the outermost block; outside the main thread the block changes nothing. (A class, not a
    generator's context manager: a block costs a third as much, and the processes enter one every period.)"""
    __slots__ = ("_main",)

    def __enter__(self):
        self._main = threading.current_thread() is threading.main_thread()
        if self._main:
            _HELD[0] += 1
        return self

    def __exit__(self, *exc) -> bool:
        if self._main:
            _HELD[0] -= 1
            if not _HELD[0] and _HELD[1] is not None:
                signum, _HELD[1] = _HELD[1], None
                raise _interrupt(signum)
        return False


def stopping() -> None:
    """The process's cleanup has begun (call it first in the `finally` that closes the links, the logs and the
    session): SIGINT and SIGTERM are ignored from now on. A signal that lands in the cleanup (a SIGTERM while the
    process is already stopping, e.g. after its peer closed the link) would otherwise cut it short: the Zenoh
    session left open, its callback threads running, and the interpreter waiting for them at exit (the process
    then ends only by SIGKILL). Outside the main thread it does nothing."""
    if threading.current_thread() is not threading.main_thread():
        return
    for sig in (signal.SIGINT, signal.SIGTERM):
        if signal.getsignal(sig) is _interrupt_once:
            signal.signal(sig, signal.SIG_IGN)


def install_signal_handlers() -> dict:
    """SIGTERM, and SIGINT unless it is ignored (a child of `spawn`), raise KeyboardInterrupt once, so that a
    terminated process unwinds like Ctrl-C (finally blocks run) and a second signal does not interrupt that.
    Returns the previous handlers (for `restore_signal_handlers`); outside the main thread, where Python cannot
    set handlers, it does nothing and returns {}."""
    old = {}
    if threading.current_thread() is not threading.main_thread():
        return old
    for sig in (signal.SIGINT, signal.SIGTERM):
        prev = signal.getsignal(sig)
        old[sig] = prev
        if not (sig == signal.SIGINT and prev == signal.SIG_IGN):
            signal.signal(sig, _interrupt_once)
    return old


def restore_signal_handlers(old: dict) -> None:
    """Put back the handlers `install_signal_handlers` replaced."""
    for sig, handler in old.items():
        signal.signal(sig, handler if handler is not None else signal.SIG_DFL)


def spawn(cmd, **popen_kwargs) -> subprocess.Popen:
    """Start a child process that ignores SIGINT: Ctrl-C in a terminal goes to the whole foreground process group,
    and the parent stops its children itself (SIGTERM, in order, `install_signal_handlers` in the child) instead of
    every process unwinding at once. The disposition is set around the fork (main thread) and inherited."""
    if threading.current_thread() is not threading.main_thread():
        return subprocess.Popen(cmd, **popen_kwargs)
    prev = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        return subprocess.Popen(cmd, **popen_kwargs)
    finally:
        signal.signal(signal.SIGINT, prev)


LINK_FAILED = 4  # the exit status of a vehicle process whose link failed (the simulator's, when its autopilot died)


def fail(prog: str, message: str, code: int = 2) -> int:
    """Print an error the user can act on and return an exit code."""
    print(f"{prog}: error: {message}", file=sys.stderr, flush=True)
    return code


class StartupError(Exception):
    """A vehicle process cannot start: the message names what to fix; `code` is the exit status."""

    def __init__(self, message: str, code: int = 2):
        super().__init__(message)
        self.code = code


def entry(body, args) -> int:
    """Run a process's `body(args)` with the signal handlers installed: its exit status, 130 on Ctrl-C before or
    after the loop's own handling (start-up, shutdown); a SIGTERM ends it cleanly, without a traceback."""
    install_signal_handlers()
    skip_exit_collection()
    try:
        return body(args)
    except KeyboardInterrupt:
        return 130


class VehicleProcess:
    """The start-up and shutdown the two vehicle processes (l1quad-sim, l1quad-autopilot) share: CPU pinning,
    messages on stderr, the Zenoh session and its publisher (`--zenoh-*`, none with --no-zenoh), the end of the
    start-up, and the spin wait of a process on a CPU of its own."""

    def __init__(self, prog: str, args):
        self.prog, self.args = prog, args
        self.session = self.pub = None
        if args.cpu is not None:
            sched.pin_self(args.cpu)

    def say(self, message: str) -> None:
        """A line on stderr, prefixed with the program's name."""
        print(f"{self.prog}: {message}", file=sys.stderr, flush=True)

    def fail(self, message: str, code: int = 2) -> int:
        """`fail` with the program's name."""
        return fail(self.prog, message, code)

    def open_telemetry(self, node: str, stream: str, where: str = ""):
        """The publisher of `node`/`stream` on a new Zenoh session (None with --no-zenoh), once a subscriber is
        there if --zenoh-wait asks; StartupError if the session does not open or nobody subscribes (`where`: the
        endpoint the message names)."""
        args = self.args
        if args.no_zenoh:
            return None
        from l1quad import telemetry  # numpy: after `require`
        try:
            self.session = telemetry.open_session(args.zenoh_listen, args.zenoh_connect,
                                                  connect_timeout_s=args.connect_timeout)
        except telemetry.SessionError as exc:
            raise StartupError(str(exc)) from None
        self.pub = telemetry.Publisher(self.session, args.vehicle_id, node, stream, guard=signals_held)
        if args.zenoh_wait > 0 and not self.pub.wait_for_subscriber(args.zenoh_wait):
            raise StartupError(f"no telemetry subscriber within {args.zenoh_wait:g} s{where}")
        return self.pub

    def started(self) -> None:
        """The start-up is over (`startup_done`); real-time scheduling if --realtime asks."""
        startup_done()
        if self.args.realtime:
            self.say(f"scheduling: {sched.realtime()}")

    def spin_wait(self):
        """On a CPU of its own (--cpu) the wait for the peer's next message spins (l1quad.sched), else None; never
        at a real-time priority (--realtime, where permitted): a spinning real-time thread keeps its CPU from every
        thread of its priority and below, the other vehicles' processes and its own Zenoh threads, as long as its
        messages keep coming within the spin (three `l1quad sitl` vehicles on two CPUs: two starved for seconds)."""
        if self.args.cpu is None or sched.real_time_class():
            return None
        return sched.SpinWait(log=self.say)

    def new_run_wait(self):
        """A new run (--serve) waits as the process's first did: pinned to --cpu again (a contended run may have
        unpinned it, `l1quad.sched.SpinWait`) with a fresh spin wait (its back-off learnt afresh), or None."""
        if self.args.cpu is not None:
            sched.pin_self(self.args.cpu)
        return self.spin_wait()

    def event(self, event) -> None:
        """Publish a lifecycle event when there is telemetry."""
        if self.pub is not None:
            self.pub.event(event)

    def close(self) -> None:
        """Flush the samples held for batching (l1quad.telemetry) and close the Zenoh session."""
        if self.session is not None:
            if self.pub is not None:
                self.pub.flush()
            self.session.close()


RESET_TOPIC = "reset"  # l1quad/<vehicle>/<node>/reset: the ground's request for a new run (docs/sitl-protocol.md)


class RunRequest:
    """One request of the ground to a process that serves run after run (`RunRequests`): `end` (end the run
    that is flying: its done event, its flight log) or a new run from `config` (the resolved scenario the process
    would read from --config, a dict) with its records in `run_dir`. `ok()` / `error(message)` answer it once."""

    def __init__(self, query, end: bool, config: dict | None, run_dir: str | None):
        self.query, self.end, self.config, self.run_dir = query, end, config, run_dir

    def _reply(self, doc: dict, err: bool) -> None:
        q, self.query = self.query, None
        if q is None:
            return
        with signals_held():
            try:
                (q.reply_err if err else lambda payload: q.reply(q.key_expr, payload))(json.dumps(doc))
            finally:
                q.drop()  # the final answer: the ground's get returns now

    def ok(self, **info) -> None:
        """Answer: done (with `info` and this process's pid)."""
        import os
        self._reply({"ok": True, "pid": os.getpid(), **info}, err=False)

    def error(self, message: str) -> None:
        """Answer: refused, with a one-line reason naming what to fix; the process goes on as before."""
        self._reply({"ok": False, "error": message}, err=True)


def parse_run_request(payload: bytes) -> tuple[bool, dict | None, str | None]:
    """(end, config, run_dir) of a reset request's JSON payload; ConfigError naming what to fix."""
    try:
        doc = json.loads(payload.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ConfigError(f"reset request: not a JSON object ({exc})") from None
    if not isinstance(doc, dict):
        raise ConfigError("reset request: not a JSON object; send {\"end\": true} or {\"config\": {...}, "
                          "\"run_dir\": \"DIR\"}")
    unknown = sorted(set(doc) - {"end", "config", "run_dir"})
    if unknown:
        raise ConfigError(f"reset request: unknown key {unknown[0]!r}; the keys are end, config and run_dir")
    if doc.get("end") is True and len(doc) == 1:
        return True, None, None
    config, run_dir = doc.get("config"), doc.get("run_dir")
    if not isinstance(config, dict) or not isinstance(run_dir, str) or not run_dir or "end" in doc:
        raise ConfigError("reset request: give {\"end\": true} alone, or \"config\" (the resolved scenario, an "
                          "object) with \"run_dir\" (the folder of the run's logs, a string)")
    return False, config, run_dir


class RunRequests:
    """The queryable `l1quad/<vehicle>/<node>/reset` of a process serving run after run (`--serve`): `poll()`
    takes the next request without blocking; one that cannot be read is answered with its error at once (the
    process keeps serving; it never raises on network input)."""

    def __init__(self, session, vehicle: str, node: str):
        from l1quad import telemetry  # numpy: after `require`
        self._q = session.declare_queryable(telemetry.key(vehicle, f"{node}/{RESET_TOPIC}"))

    def poll(self) -> RunRequest | None:
        """The next well-formed request, or None."""
        while True:
            q = self._q.try_recv()
            if q is None:
                return None
            payload = q.payload.to_bytes() if q.payload is not None else b""
            try:
                end, config, run_dir = parse_run_request(payload)
            except ConfigError as exc:
                RunRequest(q, False, None, None).error(str(exc))
                continue
            return RunRequest(q, end, config, run_dir)
