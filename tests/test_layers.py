"""The layer contract of docs/architecture.md, enforced with grimp's import graph.

Layers, highest first; a layer may import only the layers below it:

    cli → scenarios → sim | tracking → estimators → frontends | robots → factors → core

``|`` marks independent siblings (neither imports the other).  The core is every
module of ``manipgraph/`` except the CLI.  Imports inside ``if TYPE_CHECKING:``
are annotations only and do not count.

The subpackages live in top-level folders mapped by ``[tool.setuptools.package-dir]``,
so grimp (which walks one package directory) is pointed at a temporary tree of
symlinks with the installed layout, in a subprocess started without ``site`` so
that the editable install's import hook does not redirect it.
"""

from __future__ import annotations

import json
import os
import site
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SUBPACKAGES = ("factors", "frontends", "robots", "estimators", "sim", "tracking", "scenarios")
# Highest first; a tuple is a group of independent siblings.
LAYERS: tuple = ("cli", "scenarios", ("sim", "tracking"), "estimators", ("frontends", "robots"), "factors")

_PROBE = r"""
import json, sys
import grimp
from grimp import Layer

layers, core = json.loads(sys.argv[1]), json.loads(sys.argv[2])
graph = grimp.build_graph("manipgraph", exclude_type_checking_imports=True)
present = {m.split(".")[1] for m in graph.modules if m.count(".") >= 1}
spec = []
for layer in layers + [core]:
    names = [n for n in ([layer] if isinstance(layer, str) else layer) if n in present]
    if names:
        spec.append(Layer(*names, independent=isinstance(layer, list) and layer is not core))
illegal = graph.find_illegal_dependencies_for_layers(layers=spec, containers={"manipgraph"})
out = sorted(f"{d.importer} -> {d.imported}: " + " | ".join(
    " -> ".join([",".join(sorted(r.heads)), *r.middle, ",".join(sorted(r.tails))]) for r in d.routes)
    for d in illegal)
frontends_to_factors = graph.find_shortest_chain("manipgraph.frontends", "manipgraph.factors", as_packages=True)
print(json.dumps({"illegal": out, "modules": len(graph.modules),
                  "frontends_to_factors": list(frontends_to_factors or [])}))
"""


def _installed_tree(tmp: Path) -> Path:
    pkg = tmp / "manipgraph"
    pkg.mkdir()
    for entry in (ROOT / "manipgraph").iterdir():
        if entry.name != "__pycache__":
            (pkg / entry.name).symlink_to(entry)
    for name in SUBPACKAGES:
        if (ROOT / name / "__init__.py").exists():
            (pkg / name).symlink_to(ROOT / name)
    return tmp


def _core_modules() -> list[str]:
    names = {p.stem if p.is_file() else p.name for p in (ROOT / "manipgraph").iterdir()
             if (p.suffix == ".py" or (p / "__init__.py").exists()) and p.name != "__pycache__"}
    return sorted(names - {"__init__", "cli"})


def check_layers(tree: Path) -> dict:
    """Run the grimp probe on a tree laid out like the installed package."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(tree), *site.getsitepackages()]))
    layers = [list(x) if isinstance(x, tuple) else x for x in LAYERS]
    res = subprocess.run([sys.executable, "-S", "-c", _PROBE, json.dumps(layers), json.dumps(_core_modules())],
                         capture_output=True, text=True, env=env, cwd=tree, timeout=120)
    assert res.returncode == 0, res.stderr
    return json.loads(res.stdout)


@pytest.fixture(scope="module")
def layer_report(tmp_path_factory) -> dict:
    return check_layers(_installed_tree(tmp_path_factory.mktemp("layers")))


def test_the_probe_sees_every_package(layer_report):
    # A probe that found only manipgraph/ would pass vacuously.
    assert layer_report["modules"] > 60


def test_no_layer_imports_a_layer_above_it(layer_report):
    assert layer_report["illegal"] == []


def test_frontends_do_not_import_factors(layer_report):
    assert layer_report["frontends_to_factors"] == []


def test_a_forbidden_import_is_caught(tmp_path):
    """The contract can fail: a core module importing the simulation layer is reported."""
    tree = _installed_tree(tmp_path)
    bad = tree / "manipgraph" / "se3.py"
    text = bad.read_text()
    bad.unlink()
    bad.write_text(text + "\nfrom manipgraph.sim import raycast  # noqa: E402\n")
    report = check_layers(tree)
    assert any(line.startswith("manipgraph.se3 -> manipgraph.sim") for line in report["illegal"]), report
