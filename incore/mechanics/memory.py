"""The impulse memory: this step's impulses kept by (pair, feature), and the next step's warm
start from them (a middle stage of the step; solve.py re-exports both).

    store_impulses       (pair, feature) → r, in contact order, at the end of a step
    warm_start           last step's impulses on the same (pair, feature), added to v:
    match_rows             each contact's row of the memory, looked for near its own (threads
                           search shares of the contacts side by side: rows.py)
    warm_start_matched     the misses looked for in a hash table, then the pushes into v in
                           contact order
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from .impulse import apply_impulse
from .jit import kernel
from .layout import A, B, FID, RN, RT, contact_key as _contact_key

contact_key = njit(cache=True)(_contact_key)


@njit(cache=True, inline="always")
def _slot(key, bits):
    """Home slot of a key in a table of 2**bits slots (Fibonacci hashing of the int64 key)."""
    return np.int64((np.uint64(key) * np.uint64(0x9E3779B97F4A7C15)) >> np.uint64(64 - bits))


@njit(cache=True)
def _key_table(wkeys, nw):
    """Open-addressing table (linear probing, at most half full) of the rows of wkeys[:nw]:
    (table, bits), table[slot] = a row or −1 (int32: 2**31 contacts are far beyond memory)."""
    bits = 4
    while (1 << bits) < 2 * nw:
        bits += 1
    table = np.full(1 << bits, -1, np.int32)
    mask = np.int64((1 << bits) - 1)
    for k in range(nw):
        h = _slot(wkeys[k], bits)
        while table[h] >= 0:
            h = (h + 1) & mask
        table[h] = k
    return table, bits


@njit(cache=True, inline="always")
def _find_key(table, bits, wkeys, key):
    """The row of wkeys holding key, or −1 (table: _key_table)."""
    mask = np.int64((1 << bits) - 1)
    h = _slot(key, bits)
    while table[h] >= 0:
        if wkeys[table[h]] == key:
            return np.int64(table[h])
        h = (h + 1) & mask
    return -1


@njit(cache=True)
def warm_start(v, invm, cint, cflt, nc, wkeys, wr, nw):
    """Start every contact from last step's impulse on the same (pair, feature), and add it to v.

    wkeys[:nw] in any order (store_impulses leaves last step's contact order); unmatched contacts
    start from zero. O(contacts): the contact order barely changes from a step to the next, so a
    contact's key is first looked for in the rows after the last match (match_rows), and only
    when it is not there in a hash table of the memory (built at the first such miss:
    warm_start_matched). Keys are unique, so this finds what a search of the sorted keys
    found."""
    found = np.empty(nc, np.int64)
    match_rows(cint, cflt, 0, nc, wkeys, wr, nw, v.shape[0], found)
    warm_start_matched(v, invm, cint, cflt, nc, wkeys, wr, nw, found)


MATCH_WINDOW = 64    # rows after the last match where match_rows looks for a contact's key first
MATCH_WIDE = 256     # then this many rows on either side of it, unless MATCH_GIVE_UP wide looks
MATCH_GIVE_UP = 8    # in a row have failed (a memory in another order: the table does it)
MISS = -2            # match_rows: not found there (warm_start_matched looks in the table)


@njit(cache=True, inline="always")
def _row_of(wkeys, nw, key, lo, hi):
    """The row of wkeys[lo:hi] (clipped to [0, nw)) holding key, or −1."""
    for k in range(max(lo, 0), min(hi, nw)):
        if wkeys[k] == key:
            return k
    return -1


@kernel
def match_rows(cint, cflt, lo, hi, wkeys, wr, nw, nb, found):
    """warm_start's search without its table, for contacts lo … hi − 1 (a share of the rows
    that threads search side by side, rows.py): found[c] = the row k of wkeys[:nw] that holds
    contact c's key, and c's impulse from wr[k]; or MISS, and nothing written. Looked for in
    the MATCH_WINDOW rows after the last match (the contact order barely changes from a step to
    the next), then MATCH_WIDE rows on either side of it (contacts gone or come since: a share
    starts with last = lo − 1). Keys are unique: a row found is the row warm_start finds."""
    last = lo - 1
    fails = 0
    for c in range(lo, hi):
        key = contact_key(cint[c, A], cint[c, B], cint[c, FID], nb)
        k = _row_of(wkeys, nw, key, last + 1, last + 1 + MATCH_WINDOW)
        if k < 0 and fails < MATCH_GIVE_UP:
            k = _row_of(wkeys, nw, key, last + 1 - MATCH_WIDE, last + 1 + MATCH_WIDE)
            fails = fails + 1 if k < 0 else 0
        if k >= 0:
            found[c] = k
            cflt[c, RN] = wr[k, 0]
            cflt[c, RT] = wr[k, 1]
            last = k
            fails = 0
        else:
            found[c] = MISS


@kernel
def has_negative_zero(v):
    """Whether some entry of v is −0."""
    found = False
    for i in range(v.shape[0]):
        for d in range(v.shape[1]):
            found |= (v[i, d] == 0.0) & (math.copysign(1.0, v[i, d]) < 0.0)
    return found


@kernel
def push_matched(v, invm, cint, cflt, nc, wr, found):
    """v += M⁻¹ Hᵀ r for every contact c with found[c] ≥ 0, r = wr[found[c]], in contact order;
    zero impulses skipped while no velocity is −0 (warm_start_matched)."""
    every = has_negative_zero(v)
    for c in range(nc):
        k = found[c]
        if k >= 0:
            rn = wr[k, 0]
            rt = wr[k, 1]
            if rn != 0.0 or rt != 0.0 or every:
                apply_impulse(v, invm, cint, cflt, c, rn, rt)


@kernel
def _misses(found, nc):
    n = 0
    for c in range(nc):
        if found[c] == MISS:
            n += 1
    return n


@kernel
def _look_up_misses(cint, cflt, nc, wkeys, wr, table, bits, nb, found):
    """found[c] for the MISSes: the row of the table (_key_table) holding c's key, or −1, and
    c's impulse (zero for −1)."""
    for c in range(nc):
        if found[c] == MISS:
            k = _find_key(table, bits, wkeys,
                          contact_key(cint[c, A], cint[c, B], cint[c, FID], nb))
            found[c] = k
            cflt[c, RN] = wr[k, 0] if k >= 0 else 0.0
            cflt[c, RT] = wr[k, 1] if k >= 0 else 0.0


@njit(cache=True)
def warm_start_matched(v, invm, cint, cflt, nc, wkeys, wr, nw, found):
    """warm_start from the rows match_rows found: its MISSes looked for in the hash table
    (built only when there is one), then every matched impulse added to v in contact order
    (push_matched). The same v, bit for bit, and zero impulses not pushed while no velocity is
    −0: v ± 0 = v for every other v under round-to-nearest, and a sum makes a −0 only from a
    −0 (and for finite rows: an infinite lever arm times a zero impulse would have pushed a
    NaN). So the open contacts of a jammed pile (60 % of the prepared 9,500-grain box's memory)
    skip the push and its read of their rows. (The loops are kernels: a table array live in the loop cost reference counts
    at every contact, 16 ns each at 9,500 grains.)"""
    if _misses(found, nc) > 0:
        table, bits = _key_table(wkeys, nw)
        _look_up_misses(cint, cflt, nc, wkeys, wr, table, bits, v.shape[0], found)
    push_matched(v, invm, cint, cflt, nc, wr, found)


@kernel
def store_impulses(cint, cflt, nc, nb, wkeys, wr):
    """Keep (pair, feature) → (r_n, r_t) of this step, in contact order (what warm_start reads
    fastest); returns their number. Simulation.impulse_memory gives them sorted by key."""
    for c in range(nc):
        wkeys[c] = contact_key(cint[c, A], cint[c, B], cint[c, FID], nb)
        wr[c, 0] = cflt[c, RN]
        wr[c, 1] = cflt[c, RT]
    return nc
