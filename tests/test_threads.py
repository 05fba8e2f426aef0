"""The thread guard (incore/mechanics/threads.py): the step's thread count chosen by timing.

The guard is driven here by a fake clock whose cost per contact-sweep depends on the thread
count, so each test knows which count is faster; the last test runs a real box with a scripted
guard and checks that changing the count between steps changes no bit and leaves the caller's
setting as it was."""
from __future__ import annotations

import hashlib

import numba
import pytest

from incore.experiment.box import build_run
from incore.experiment.params import RunParams
from incore.experiment.tile import tile_sample
from incore.mechanics import layout as L, threads as T


class FakeStep:
    """A clock and a step whose cost per unit of work is cost[n] on n threads."""

    def __init__(self, cost):
        self.cost = cost
        self.now = 0
        self.guard = T.ThreadGuard(2, clock=lambda: self.now)
        self.counts = []

    def run(self, steps, work=1000.0):
        for _ in range(steps):
            n = self.guard.count()
            self.counts.append(n)
            self.now += int(self.cost[n] * work)
            self.guard.done(work)


def test_a_guard_keeps_the_threads_that_pay_and_probes_ever_less():
    """Two threads at half the cost of one: the guard keeps two, probes one thread first after
    FIRST_PROBE steps and then at doubling intervals, so over 10,000 steps the probes take a few
    dozen steps. Fails if it switches to the dearer count or probes at a fixed interval."""
    f = FakeStep({1: 10.0, 2: 5.0})
    f.run(10_000)
    assert f.guard.chosen == 2 and f.guard.switches == 0
    ones = [k for k, n in enumerate(f.counts) if n == 1]
    assert ones[0] == T.FIRST_PROBE and len(ones) % T.PROBE == 0
    assert len(ones) <= T.PROBE * 8           # 20, 226, 632, 1,438, 3,044, 6,250, ...


def test_a_guard_drops_threads_that_cost_and_takes_them_back_when_they_pay():
    """Two threads dearer than one (a busy core): after the first probe the guard runs one
    thread; when two pay again it goes back to them at a later probe (within PROBE_EVERY_MAX
    steps). Fails if it stays on the dearer count or changes on a difference inside its
    margin."""
    f = FakeStep({1: 10.0, 2: 30.0})
    f.run(T.FIRST_PROBE + T.PROBE)
    assert f.guard.chosen == 1 and f.guard.switches == 1
    f.run(1000)
    assert f.guard.chosen == 1 and f.guard.switches == 1
    f.cost[2] = 4.0
    f.run(T.PROBE_EVERY_MAX + T.PROBE)
    assert f.guard.chosen == 2 and f.guard.switches == 2
    g = FakeStep({1: 10.0, 2: 10.0 / (0.5 + 0.5 * T.MARGIN)})   # one thread a bit cheaper
    g.run(5000)
    assert g.guard.chosen == 2 and g.guard.switches == 0


class Scripted:
    """A guard that asks for 2, 1, 2, 1, ... threads, whatever the times."""

    def __init__(self, allowed):
        self.allowed = allowed
        self.k = 0

    def count(self):
        self.k += 1
        return 2 if self.k % 2 else 1

    def done(self, work):
        pass


def _hash(sim, steps, allowed):
    for _ in range(steps):
        sim.step()
        assert numba.get_num_threads() == allowed        # the caller's count, after every step
    keys, r = sim.impulse_memory()
    return hashlib.sha256(sim.q.tobytes() + sim.v.tobytes() + r.tobytes()).hexdigest()


def test_the_count_changed_between_steps_changes_no_bit(paper_sample):
    """The paper box tiled 3 × 3 in the coloured order, 12 steps with the thread count flipped
    at every step against 12 steps at the caller's count: the same bits, and the caller's count
    as it was after each step. Fails if the guard's count leaks out of the step, or if some
    stage's bits depended on the thread count."""
    allowed = _two_threads()
    sample = tile_sample(paper_sample, 3, 3)
    fixed = build_run(sample, RunParams(nlgs_order="coloured"))
    fixed.adapt_threads = False
    flipped = build_run(sample, RunParams(nlgs_order="coloured"))
    flipped.thread_guard = Scripted(allowed)
    assert _hash(flipped, 12, allowed) == _hash(fixed, 12, allowed)
    assert flipped.thread_guard.k == 12


def _two_threads():
    allowed = numba.get_num_threads()
    if allowed < 2:
        pytest.fail("numba allows one thread here: the test needs two (NUMBA_NUM_THREADS)")
    return allowed


def test_the_guard_follows_the_callers_count(paper_sample):
    """A caller that sets one thread between steps gets steps on one thread, the guard left
    alone (no probe of one thread against itself); set back, the same guard goes on; a count
    other than the guard's gets a new guard for it. Fails if the guard keeps the count it first
    saw (a raised count never used)."""
    allowed = _two_threads()
    sim = build_run(tile_sample(paper_sample, 3, 3), RunParams(nlgs_order="coloured"))
    sim.step()
    first = sim.thread_guard
    assert first is not None and first.allowed == allowed
    numba.set_num_threads(1)
    try:
        for _ in range(3):
            sim.step()
            assert sim.par[L.P_THREADS] == 1 and numba.get_num_threads() == 1
        assert sim.thread_guard is first          # untouched while the caller allows one
    finally:
        numba.set_num_threads(allowed)
    sim.step()
    assert sim.thread_guard is first and sim.par[L.P_THREADS] == allowed
    sim.thread_guard.allowed = allowed + 1       # as if the caller's count had changed
    sim.step()
    assert sim.thread_guard is not first and sim.thread_guard.allowed == allowed
