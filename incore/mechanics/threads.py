"""The step's thread count, chosen as the run goes by timing it: threads that do not pay are
dropped, and taken back when they pay again.

On free cores two threads pay from a few thousand grains on (the prepared 9,500-grain box
1.4× in the coloured order, docs/performance/scale.md). On a core that another process holds,
every join of the sweep waits for a time slice, and two threads cost more than one: the prepared
9,500-grain box with one busy loop beside it took 59 ms a step on one thread, 94–98 on two under
TBB and 93–338 under OpenMP, whose waiting threads spin. The thread count changes no bits
(coloured.py, detect.py), so the wrapper may change it between any two steps:

    ThreadGuard   times each step per contact-sweep at the count it has chosen, and now and
                  then makes a probe of PROBE steps at the other count (one thread, or all that
                  numba allows); the other count is kept when its median cost is below MARGIN
                  times the chosen one's over the last PROBE steps. Probes come FIRST_PROBE steps
                  in, then every PROBE_EVERY steps, the interval doubled after each probe that
                  changes nothing (up to PROBE_EVERY_MAX) and reset after one that does.

system.Simulation runs one when `adapt_threads` is on (the default) and numba allows more than
one thread (a new one when the caller's count changes; none while it is one); `vibro bench`,
which measures fixed counts, turns it off.
"""
from __future__ import annotations

import time
from statistics import median

FIRST_PROBE = 20        # steps at the start before the first probe (the first step compiles)
PROBE = 6               # steps of a probe, and the chosen count's last steps it is held against
PROBE_EVERY = 200       # steps at the chosen count between probes, at first
PROBE_EVERY_MAX = 3200  # ... doubled after each probe that changed nothing, up to this
MARGIN = 0.85           # the other count is taken when its median cost is below this × the chosen


class ThreadGuard:
    """The thread count of each step (module docstring). `count()` gives it for the next step;
    `done(work)` after the step, with its work (contacts × sweeps), records its time."""

    def __init__(self, allowed: int, clock=time.perf_counter_ns):
        self.allowed = allowed          # the most threads numba allows (> 1)
        self.chosen = allowed
        self.clock = clock
        self.recent = []                # costs of the chosen count's last PROBE steps
        self.trial = []                 # costs of the probe under way
        self.probing = 0                # probe steps left
        self.until = FIRST_PROBE        # chosen-count steps before the next probe
        self.every = PROBE_EVERY
        self.switches = 0
        self._t0 = 0

    @property
    def other(self) -> int:
        return 1 if self.chosen > 1 else self.allowed

    def count(self) -> int:
        """The thread count for the next step (the probe's while one is under way); starts its
        clock."""
        self._t0 = self.clock()
        return self.other if self.probing else self.chosen

    def done(self, work: float) -> None:
        """After the step that count() started, of `work` contact-sweeps."""
        cost = (self.clock() - self._t0) / max(work, 1.0)
        if self.probing:
            self.trial.append(cost)
            self.probing -= 1
            if not self.probing:
                self._judge()
            return
        self.recent = (self.recent + [cost])[-PROBE:]
        self.until -= 1
        if self.until <= 0 and len(self.recent) == PROBE:
            self.probing = PROBE
            self.trial = []

    def _judge(self) -> None:
        if median(self.trial) < MARGIN * median(self.recent):
            self.chosen = self.other
            self.recent = self.trial[-PROBE:]
            self.switches += 1
            self.every = PROBE_EVERY
        else:
            self.every = min(2 * self.every, PROBE_EVERY_MAX)
        self.until = self.every
