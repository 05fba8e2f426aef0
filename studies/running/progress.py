"""Progress shown while a study or a run goes.

    Progress(total, desc, unit, quiet, start)  the study's bar: tasks weighted by their
                                        estimated cost
    poll(watch, bar), watching(watch, bar)  read the run folders of the tasks in flight (their
                                        progress.json, incore.experiment.rundir) into the bar
    run_bar(n_steps, quiet)             `vibro run`'s bar: (callback, close)
    prep_reporter()                     `vibro prepare`'s progress callback (no known end)
    note_compiling(quiet)               a terminal's line before a first step that will compile

A study's bar moves while its runs go: every POLL_EVERY wall seconds the runner reads each
unfinished run's progress.json and counts fraction × the run's weight; a finished (or failed)
run then books exactly its whole weight in place of that part, so the bar ends at its total and
reaches it only then (a run in flight counts at most RUNNING_CAP of its weight). The bar starts
from the checkpoints the unfinished runs will resume from (work the ETA's rate leaves out). Only
the run folders are read: it works the same for the local pool and for a Dask cluster on a
shared file system, the workers send nothing. On a terminal a tqdm bar; otherwise (a log) one
line per finished task and at most one line every LINE_EVERY seconds while they go.
"""
from __future__ import annotations

import contextlib
import math
import sys
import threading
import time

from incore.experiment.rundir import read_progress

POLL_EVERY = 2.0      # wall s between two looks at the folders of the runs in flight
LINE_EVERY = 30.0     # wall s between two progress lines in a log (besides one per finished task)
RUNNING_CAP = 0.99    # a run not yet returned counts at most this fraction of its weight
_clock = time.perf_counter


class Progress:
    """A tqdm bar with ETA on a terminal; otherwise lines for logs. update(w, label) books a
    finished task, partial(label, fraction, w) a task in flight."""

    def __init__(self, total, desc, unit, quiet=False, start=None):
        """start: {label: (fraction, weight)} of tasks partly done before (resumed runs'
        checkpoints): the bar starts there and the ETA's rate counts only what is done now."""
        self.total, self.desc, self.unit, self.quiet = total, desc, unit, quiet
        self.n, self.t0 = 0, _clock()
        self.booked, self.finished = [], set()
        self.going = {k: min(RUNNING_CAP, max(0.0, f)) * w for k, (f, w) in (start or {}).items()
                      if f > 0}
        self.initial = self.done
        self.last_line, self.lock = self.t0, threading.Lock()
        self.shown = []        # every value shown (for the tests: the total is reached once)
        self.bar = None
        if not quiet and sys.stderr.isatty():
            from tqdm import tqdm
            self.bar = tqdm(total=total, initial=self.initial, desc=desc, unit=unit,
                            file=sys.stderr,
                            bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.1f}/{total:.1f} "
                                       "{unit} [{elapsed}<{remaining}]")

    @property
    def done(self) -> float:
        """The weight done: the finished tasks' (math.fsum: the same in any order, so all of
        them give exactly the fsum total) and the parts of the tasks in flight."""
        return min(self.total, math.fsum(self.booked) + math.fsum(self.going.values()))

    def update(self, amount, label):
        with self.lock:
            self.going.pop(label, None)
            self.finished.add(label)
            self.booked.append(amount)
            self.n += 1
            self._show(label)

    def partial(self, label, fraction, weight):
        """A task in flight is `fraction` done (never moves the bar back, nor past RUNNING_CAP)."""
        with self.lock:
            part = min(RUNNING_CAP, max(0.0, fraction)) * weight
            if label in self.finished or part <= self.going.get(label, 0.0):
                return
            self.going[label] = part
            self._show(None)

    def _show(self, label):
        done = self.done
        self.shown.append(done)
        if self.bar is not None:
            self.bar.n = done
            self.bar.refresh()
            return
        now = _clock()
        if self.quiet or (label is None and now - self.last_line < LINE_EVERY):
            return
        self.last_line = now
        el = now - self.t0
        now_done = done - self.initial
        eta = el / now_done * (self.total - done) if now_done > 0 else float("nan")
        going = f", {len(self.going)} going" if self.going else ""
        print(f"{self.desc}: {done:.1f}/{self.total:.1f} {self.unit} ({self.n} done{going}, "
              f"{el:.0f} s elapsed, ETA {eta:.0f} s){' ' + label if label else ''}",
              file=sys.stderr, flush=True)

    def close(self):
        if self.bar is not None:
            self.bar.close()


def poll(watch: dict, bar: Progress):
    """Read the progress of every watched run {label: (run folder, weight)} into the bar."""
    for label, (folder, weight) in list(watch.items()):   # the runner may drop one meanwhile
        f = read_progress(folder)
        if f is not None:
            bar.partial(label, f, weight)


@contextlib.contextmanager
def watching(watch: dict, bar: Progress, every: float | None = None):
    """Poll the watched runs from a thread every `every` s (POLL_EVERY) while the block runs
    (for the runs made in this process, one after the other)."""
    stop = threading.Event()

    def loop():
        while not stop.wait(POLL_EVERY if every is None else every):
            poll(watch, bar)

    th = threading.Thread(target=loop, daemon=True)
    if watch:
        th.start()
    try:
        yield
    finally:
        stop.set()
        if watch:
            th.join()


def run_bar(n_steps: int, quiet: bool, desc: str = "run"):
    """(callback(done, total), close()) of one run: a tqdm bar on a terminal (shown after 2 s);
    in a log a line at every tenth of the steps once 2 s have passed since the first call (a
    shorter run prints nothing); (None, no-op) when quiet."""
    if quiet:
        return None, lambda: None
    if sys.stderr.isatty():
        from tqdm import tqdm
        bar = tqdm(total=n_steps, desc=desc, unit="step", delay=2.0, file=sys.stderr)

        def show(done, total):
            bar.total = total
            bar.n = done
            bar.refresh()
        return show, bar.close
    state = {"t0": None, "tenth": 0}

    def line(done, total):
        now = _clock()
        if state["t0"] is None:
            state["t0"] = now
        tenth = int(10 * done / total) if total else 0
        if tenth > state["tenth"] and now - state["t0"] >= 2.0:
            state["tenth"] = tenth
            print(f"{desc}: {100 * done / total:.0f}% ({done}/{total} steps, "
                  f"{now - state['t0']:.0f} s)", file=sys.stderr, flush=True)
    return line, lambda: None


def prep_reporter():
    """A preparation's progress callback(phase, t, info) (it has no known end): a status line on
    a terminal, a line of phase, time and state every LINE_EVERY s of wall time in a log."""
    text = lambda phase, t, info: (f"{phase} t={t:.2f} s "
                                   + " ".join(f"{k}={v:.3g}" for k, v in info.items()))
    if sys.stderr.isatty():
        from tqdm import tqdm
        bar = tqdm(total=None, desc="prepare", delay=2.0, file=sys.stderr,
                   bar_format="{desc}: {postfix} [{elapsed}]")
        return lambda phase, t, info: bar.set_postfix_str(text(phase, t, info))
    t0 = _clock()
    last = [t0]

    def line(phase, t, info):
        now = _clock()
        if now - last[0] >= LINE_EVERY:
            last[0] = now
            print(f"prepare [{now - t0:.0f} s]: {text(phase, t, info)}", file=sys.stderr,
                  flush=True)
    return line


def note_compiling(quiet: bool = False) -> None:
    """One line on a terminal's stderr when the solver's kernels are not in numba's on-disk
    cache (a new install, or an edit of incore/): the first step then compiles for about 20 s
    before any bar can move, and a silent wait that long looks like a hang. Not in a log, whose
    lines carry their times (and where an error stays the one line it is)."""
    if quiet or not sys.stderr.isatty():
        return
    from incore.mechanics.kernels import compiled_on_disk
    if not compiled_on_disk():
        print("compiling the solver's kernels first (once after an install or an edit of "
              "incore/: about 20 s)", file=sys.stderr, flush=True)
