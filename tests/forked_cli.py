"""``dtsbench ARGS`` in a process of its own, without paying torch's, Open3D's and matplotlib's imports
for every run (not a test module).

A server process (a fresh interpreter: no pytest, no threads) imports the modules a run needs once;
each run is then a ``fork`` of it that points stdin at /dev/null and stdout/stderr at files, reseeds
what a fresh interpreter seeds from the OS (``random``, NumPy's global generator), and runs the
``dtsbench`` entry point (``dtsbench.cli.entry``, what ``python -m dtsbench.cli`` and the installed
command run) to the end of the interpreter: the exit status, a signal (a crash: a negative status,
as ``subprocess`` gives it), a traceback and everything the run or a C library prints are those of
the run alone. What a fork shares with the other runs is what the imports made, before any run.

Use it for runs whose subject is what the command does with its input; the tests of the command
line itself (the installed script, its imports) keep real ``subprocess`` runs.
"""
from __future__ import annotations

import json
import os
import select
import signal
import subprocess
import sys
import tempfile
from pathlib import Path

# What ``dtsbench evaluate`` imports on the way (its slow imports: torch through the checkpoint
# reader, Open3D, SciPy, matplotlib as the product selects it), imported once by the server.
EVALUATE = ("import torch, open3d, scipy.ndimage\n"
            "import dtsbench.cli, dtsbench.evaluation.evaluate, dtsbench.segmenters.dblidarnet.checkpoint\n"
            "import dtsbench.segmenters.projection.range_segments, dtsbench.fusers.association\n"
            "from dtsbench.outputs.plots import pyplot\n"
            "pyplot()\n")

_SERVER = r'''
import json, os, sys
exec(sys.argv[1])
requests, replies = sys.stdin.buffer, sys.stdout
while True:
    line = requests.readline()
    if not line:
        break
    req = json.loads(line)
    replies.flush()
    sys.stderr.flush()
    pid = os.fork()
    if pid == 0:                       # the run: a process of its own from here on
        null = os.open(os.devnull, os.O_RDONLY)
        out = os.open(req["stdout"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        err = os.open(req["stderr"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        for fd, to in ((null, 0), (out, 1), (err, 2)):
            os.dup2(fd, to)
            os.close(fd)
        del requests, replies
        import random
        import numpy
        random.seed()
        numpy.random.seed()
        if req["cwd"]:
            os.chdir(req["cwd"])
        os.environ.clear()
        os.environ.update(req["env"])
        sys.argv = ["dtsbench", *req["argv"]]
        from dtsbench.cli import entry
        entry()                        # raises SystemExit: the interpreter ends as a run's does
        sys.exit(0)
    replies.write(json.dumps({"pid": pid}) + "\n")
    replies.flush()
    _, status = os.waitpid(pid, 0)
    code = -os.WTERMSIG(status) if os.WIFSIGNALED(status) else os.WEXITSTATUS(status)
    replies.write(json.dumps({"returncode": code}) + "\n")
    replies.flush()
'''


class ForkedCli:
    """``run(argv)`` -> ``subprocess.CompletedProcess`` (text) of ``dtsbench *argv``; see the module."""

    def __init__(self, preload: str = EVALUATE):
        self.proc = subprocess.Popen([sys.executable, "-c", _SERVER, preload], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, bufsize=0)
        self.buf = b""   # what the server said past the last whole line read (select sees only the pipe)
        self.tmp = tempfile.TemporaryDirectory(prefix="forked-cli-")
        self.count = 0

    def _reply(self, timeout: float) -> dict:
        fd = self.proc.stdout.fileno()
        while b"\n" not in self.buf:
            ready, _, _ = select.select([fd], [], [], timeout)
            chunk = os.read(fd, 65536) if ready else b""
            if not chunk:
                raise RuntimeError(f"the forked-cli server stopped or timed out (exit {self.proc.poll()})")
            self.buf += chunk
        line, self.buf = self.buf.split(b"\n", 1)
        return json.loads(line)

    def run(self, argv, timeout: float = 300, cwd=None, env=None) -> subprocess.CompletedProcess:
        argv = [str(a) for a in argv]
        self.count += 1
        out, err = (Path(self.tmp.name) / f"{self.count}.{k}" for k in ("out", "err"))
        req = {"argv": argv, "stdout": str(out), "stderr": str(err), "cwd": str(cwd) if cwd else None,
               "env": dict(os.environ if env is None else env)}
        data = memoryview(json.dumps(req).encode() + b"\n")
        while data:                    # an unbuffered pipe may take part of it at a time
            data = data[self.proc.stdin.write(data):]
        pid = self._reply(60)["pid"]
        try:
            code = self._reply(timeout)["returncode"]
        except RuntimeError:
            os.kill(pid, signal.SIGKILL)
            self._reply(60)
            raise subprocess.TimeoutExpired(["dtsbench", *argv], timeout) from None
        text = [p.read_text(errors="replace") for p in (out, err)]
        out.unlink()
        err.unlink()
        return subprocess.CompletedProcess(["dtsbench", *argv], code, text[0], text[1])

    def close(self) -> None:
        self.proc.stdin.close()
        self.proc.wait(timeout=60)
        self.proc.stdout.close()
        self.tmp.cleanup()


def as_subprocess_run(cli: ForkedCli):
    """A stand-in for ``subprocess.run`` that runs ``[python, -m, dtsbench.cli, ARGS...]`` through ``cli``
    (and refuses any other command)."""

    def run(cmd, capture_output=True, text=True, timeout=300, **kw):
        assert list(cmd[:3]) == [sys.executable, "-m", "dtsbench.cli"] and capture_output and text and not kw, cmd
        return cli.run(cmd[3:], timeout=timeout)

    return run
