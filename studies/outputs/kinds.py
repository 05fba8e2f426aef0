"""The study kinds, listed once: each a module of outputs/ with its own summary, tables,
figures and report section (section.Kind). A study is of the first kind whose `is_for` accepts
it (the [analysis] table names it: `size = {...}`, `longtime`, `convergence`, `choices`; or,
last, several engines on the same packings); a study of none of them (`paper`) has the generic
outputs only."""
from __future__ import annotations

from . import choices, convergence, crosscheck, longtime, size

KINDS = (convergence.KIND, size.KIND, longtime.KIND, choices.KIND, crosscheck.KIND)


def of(study):
    """The study's kind, or None."""
    return next((k for k in KINDS if k.is_for(study)), None)
