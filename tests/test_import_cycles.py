"""No import cycle between the package's modules, counting imports inside functions.

import-linter's layer contracts (pyproject.toml) keep the layers apart; this test also catches a
cycle inside one layer (two modules of ``agents.benchmark`` importing each other, say), which
the contracts cannot see. The import graph is grimp's, import-linter's own (every ``import``
statement, at any depth).
"""

from __future__ import annotations

import networkx as nx
import pytest

grimp = pytest.importorskip("grimp", reason="grimp comes with import-linter (the dev extra)")


def _module_graph() -> nx.DiGraph:
    graph = grimp.build_graph("coopvln_env", "agents")
    g = nx.DiGraph()
    for module in graph.modules:
        for imported in graph.find_modules_directly_imported_by(module):
            # A package importing its own submodules (re-exports), or a submodule its package,
            # is not a cycle between files.
            if imported.startswith(module + ".") or module.startswith(imported + "."):
                continue
            g.add_edge(module, imported)
    return g


def test_no_import_cycle_between_modules():
    cycles = [sorted(c) for c in nx.strongly_connected_components(_module_graph()) if len(c) > 1]
    assert not cycles, f"import cycles (imports inside functions count): {cycles}"


def test_the_cycle_check_sees_imports_inside_functions(tmp_path, monkeypatch):
    """A cycle whose one edge is an import inside a function is found."""
    pkg = tmp_path / "cyc"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("import cyc.b\n")
    (pkg / "b.py").write_text("def f():\n    import cyc.a\n    return cyc.a\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    graph = grimp.build_graph("cyc")
    assert "cyc.a" in graph.find_modules_directly_imported_by("cyc.b")
