"""The package layout keeps its rules: who may import whom, and modules of one job each.

Read from the source with `ast` (no import is executed), so a rule broken anywhere in a module —
at the top or inside a function — fails here.
"""
import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
MAX_LINES = 500


def modules(package):
    return sorted((ROOT / package).rglob("*.py"))


def imported(path: Path) -> set[str]:
    """Absolute names of every module `path` imports (relative imports resolved)."""
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    pkg = parts[:-1] if parts[-1] != "__init__" else parts[:-1]
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = pkg[: len(pkg) - node.level + 1] if node.level else []
            mod = ".".join(base + ([node.module] if node.module else []))
            names.add(mod)
            if node.module is None or node.level:   # `from . import x`: x may be a module
                names.update(f"{mod}.{a.name}" for a in node.names)
    return names


def offenders(package, forbidden):
    out = []
    for path in modules(package):
        bad = sorted(n for n in imported(path) for f in forbidden if n == f or n.startswith(f + "."))
        if bad:
            out.append(f"{path.relative_to(ROOT)}: {', '.join(bad)}")
    return out


def test_imported_resolves_relative_imports():
    """The checker itself: it sees a relative import two levels up and a plain one."""
    names = imported(ROOT / "studies" / "outputs" / "figures.py")
    assert "studies.analysis" in names and "matplotlib" in names


@pytest.mark.parametrize("package", ["incore", "studies"])
def test_no_module_over_500_lines(package):
    long = [f"{p.relative_to(ROOT)} ({n})" for p in modules(package)
            if (n := len(p.read_text().splitlines())) > MAX_LINES]
    assert not long, "modules over 500 lines: " + "; ".join(long)


@pytest.mark.parametrize("module", ["reference.py", "reference_detect.py"])
def test_reference_shares_only_the_layout_with_the_kernels(module):
    bad = imported(ROOT / "incore" / "mechanics" / module) & {
        "incore.mechanics.kernels", "incore.mechanics.detect", "incore.mechanics.solve", "numba"}
    assert not bad, bad


def test_mechanics_knows_nothing_of_the_experiment():
    assert not offenders("incore/mechanics", ["incore.experiment", "studies", "matplotlib"])


def test_incore_never_imports_studies_or_plotting():
    assert not offenders("incore", ["studies", "matplotlib", "pandas"])


def test_analysis_is_pure():
    """One schema for both engines: the analysis reads tables, never the solver or a plot."""
    assert not offenders("studies/analysis", ["incore", "matplotlib", "studies.views",
                                              "studies.running", "studies.outputs", "studies.cli"])


def test_views_and_outputs_never_import_the_runner():
    assert not offenders("studies/views", ["incore", "studies.running", "studies.outputs"])
    assert not offenders("studies/outputs", ["studies.running", "incore.mechanics"])


def test_running_never_imports_outputs_or_plotting():
    assert not offenders("studies/running", ["studies.outputs", "studies.views", "matplotlib"])
