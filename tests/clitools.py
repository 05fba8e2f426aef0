"""`vibro ARGS` in the test's own process: studies.cli.main with stdout and stderr captured and
the environment patched for the call, giving what a subprocess would (returncode, stdout,
stderr) without starting an interpreter and importing numba again (1-2 s a call).

Python warnings are not on stderr here (pytest records them): test a warning's line with a
real process (`vibro_process`). Every subprocess of the tests has a timeout (TIMEOUT s unless
given), so a hang fails its test instead of hanging CI."""
from __future__ import annotations

import contextlib
import io
import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
TIMEOUT = 300      # s, a subprocess of the tests at most (a short run or a quick study's part)


@dataclass
class Result:
    returncode: int
    stdout: str
    stderr: str


@contextlib.contextmanager
def patched_env(env):
    old = {k: os.environ.get(k) for k in env}
    os.environ.update({k: str(v) for k, v in env.items()})
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def vibro_main(*args, env=None) -> Result:
    """studies.cli.main([ARGS]) with stdout/stderr captured and env (a dict) set for the call."""
    from studies.cli import main
    out, err = io.StringIO(), io.StringIO()
    with patched_env(env or {}), contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc = main([str(a) for a in args])
        except SystemExit as e:        # --help and --version leave through argparse
            rc = e.code if isinstance(e.code, int) else (0 if e.code is None else 2)
    return Result(rc, out.getvalue(), err.getvalue())


def vibro_process(*args, env=None, timeout=TIMEOUT, **kw) -> subprocess.CompletedProcess:
    """`python -m studies.cli ARGS` in a new process (env added to os.environ), with a timeout."""
    return subprocess.run([sys.executable, "-m", "studies.cli", *map(str, args)], cwd=kw.pop("cwd", REPO),
                          env=dict(os.environ, **{k: str(v) for k, v in (env or {}).items()}),
                          capture_output=True, text=True, timeout=timeout, **kw)
