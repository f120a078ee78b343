"""Finding and running the ``arcpro`` command from QGIS's Python (no QGIS, no arcpro_geo imports).

Where ``arcpro`` is looked for, first found wins (:func:`find_arcpro`):

1. the Processing setting "arcpro executable" (Settings > Options > Processing > Providers);
2. the environment variable ``ARCPRO_EXECUTABLE``;
3. the install that built the plugin zip (``arcpro qgis-plugin`` records its own executable in
   ``arcpro_install.txt`` next to this file), when it is still there;
4. ``arcpro`` on ``PATH``.

Each may name the executable itself or a folder holding it (``DIR/arcpro``, ``DIR/bin/arcpro``:
a virtual environment). :func:`run_arcpro` runs it, hands every ``--progress json`` event and
every other output line to callbacks while it runs, and on cancel sends it SIGINT, the Ctrl-C a
run checkpoints on (exit 130; the same command resumes it).
"""
from __future__ import annotations

import json
import os
import queue
import shutil
import signal
import subprocess
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

ENV_VAR = "ARCPRO_EXECUTABLE"
RECORD_FILE = "arcpro_install.txt"
EXIT_PARTIAL, EXIT_INTERRUPTED, EXIT_TERMINATED = 1, 130, 143
#: How long a cancelled run may take to checkpoint after SIGINT before it gets SIGTERM, then SIGKILL.
CANCEL_GRACE_S = 120.0
#: Variables of QGIS's own Python that must not leak into arcpro's (another interpreter, other packages).
_DROP_ENV = ("PYTHONPATH", "PYTHONHOME", "PYTHONSTARTUP", "PYTHONUSERBASE")


class ArcproNotFound(RuntimeError):
    """No usable ``arcpro`` executable: the message says where it looked and how to configure one."""


def _executable_in(candidate: str) -> str | None:
    p = Path(os.path.expanduser(candidate))
    for c in (p, p / "arcpro", p / "bin" / "arcpro", p / "Scripts" / "arcpro.exe"):
        if c.is_file() and os.access(c, os.X_OK):
            return str(c)
    return None


def recorded_arcpro() -> str:
    """The executable recorded by ``arcpro qgis-plugin`` when it built this plugin ('' if none)."""
    rec = Path(__file__).with_name(RECORD_FILE)
    try:
        return rec.read_text(encoding="utf-8").strip()
    except OSError:
        return ""


def find_arcpro(setting: str = "", environ=None) -> str:
    """The ``arcpro`` executable to run (see the module docstring for the order), or ArcproNotFound.

    A value the user configured (the setting, the variable) that names no executable is an error,
    not skipped: running another arcpro than the one asked for would hide the mistake."""
    environ = os.environ if environ is None else environ
    for where, value in (("the Processing setting 'arcpro executable'", setting),
                         (f"${ENV_VAR}", environ.get(ENV_VAR, ""))):
        if value and value.strip():
            found = _executable_in(value.strip())
            if not found:
                raise ArcproNotFound(f"{where} is {value.strip()}, which is no arcpro executable (nor a folder "
                                     "holding arcpro or bin/arcpro): correct or clear it")
            return found
    tried = []
    recorded = recorded_arcpro()
    if recorded:
        found = _executable_in(recorded)
        if found:
            return found
        tried.append(f"the install that built the plugin ({recorded}: gone)")
    on_path = shutil.which("arcpro", path=environ.get("PATH"))
    if on_path:
        return on_path
    tried.append("PATH (no arcpro)")
    raise ArcproNotFound("the arcpro command of arcpro-geo was not found; looked at " + " and ".join(tried)
                         + ". Install arcpro-geo (pip install 'arcpro-geo[all]') and set the Processing "
                         f"setting 'arcpro executable' (or ${ENV_VAR}) to its arcpro")


def child_environment(environ=None) -> dict:
    """The environment for arcpro: QGIS's, without its Python search paths."""
    env = dict(os.environ if environ is None else environ)
    for k in _DROP_ENV:
        env.pop(k, None)
    return env


def parse_event(line: str) -> dict | None:
    """A ``--progress json`` event, or None for any other line."""
    s = line.strip()
    if not s.startswith("{"):
        return None
    try:
        d = json.loads(s)
    except ValueError:
        return None
    return d if isinstance(d, dict) and isinstance(d.get("event"), str) else None


@dataclass
class ArcproResult:
    command: list
    returncode: int
    cancelled: bool  # cancel was asked for and the process stopped on it
    stdout: list = field(default_factory=list)  # plain lines
    stderr: list = field(default_factory=list)  # plain lines (events excluded)
    events: list = field(default_factory=list)

    @property
    def error(self) -> str:
        """arcpro's own one-line error message (``arcpro CMD: error: ...``), else the last stderr line."""
        errors = [l for l in self.stderr if ": error: " in l]
        return (errors or self.stderr or [f"exit code {self.returncode}"])[-1]


def _pump(stream, name: str, q: "queue.Queue") -> None:
    for line in iter(stream.readline, ""):
        q.put((name, line.rstrip("\n")))
    stream.close()
    q.put((name, None))


def run_arcpro(executable: str, args: list, *, on_event=None, on_line=None, is_canceled=lambda: False,
               environ=None, cwd=None, poll_s: float = 0.1) -> ArcproResult:
    """Run ``executable args...`` to its end; ``on_event(dict)`` for each progress event,
    ``on_line(stream_name, text)`` for other lines, both called in this thread as they arrive.

    When ``is_canceled()`` turns true the process gets SIGINT (a clean, resumable stop), SIGTERM
    after :data:`CANCEL_GRACE_S` and SIGKILL after as long again."""
    command = [executable, *map(str, args)]
    proc = subprocess.Popen(command, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, encoding="utf-8", errors="replace", bufsize=1,
                            env=child_environment(environ), cwd=cwd)
    q: "queue.Queue" = queue.Queue()
    readers = [threading.Thread(target=_pump, args=(s, n, q), daemon=True)
               for s, n in ((proc.stdout, "stdout"), (proc.stderr, "stderr"))]
    for t in readers:
        t.start()
    result = ArcproResult(command, 0, False)
    open_streams, cancel_sent, escalation = 2, None, 0
    try:
        while open_streams or proc.poll() is None:
            try:
                name, line = q.get(timeout=poll_s)
            except queue.Empty:
                name = line = None
            if name is not None and line is None:
                open_streams -= 1
            elif line is not None:
                ev = parse_event(line) if name == "stderr" else None
                if ev is not None:
                    result.events.append(ev)
                    if on_event:
                        on_event(ev)
                else:
                    getattr(result, name).append(line)
                    if on_line:
                        on_line(name, line)
            if cancel_sent is None and proc.poll() is None and is_canceled():
                proc.send_signal(signal.SIGINT)
                cancel_sent = time.monotonic()
            elif cancel_sent is not None and proc.poll() is None:
                waited = time.monotonic() - cancel_sent
                if escalation == 0 and waited > CANCEL_GRACE_S:
                    proc.terminate()
                    escalation = 1
                elif escalation == 1 and waited > 2 * CANCEL_GRACE_S:
                    proc.kill()
                    escalation = 2
    finally:
        if proc.poll() is None:  # an exception in a callback: do not leave arcpro running
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=CANCEL_GRACE_S)
            except subprocess.TimeoutExpired:
                proc.kill()
    result.returncode = proc.wait()
    result.cancelled = cancel_sent is not None and result.returncode in (EXIT_INTERRUPTED, EXIT_TERMINATED,
                                                                          -signal.SIGKILL)
    return result
