"""Every subpackage on disk is declared in pyproject.toml, so a regular (non-editable) install ships it."""

import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_every_package_directory_is_declared():
    tool = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    declared = set(tool["packages"])
    package_dir = tool["package-dir"]
    on_disk = set()
    for name, folder in package_dir.items():
        for init in (ROOT / folder).rglob("__init__.py"):
            rel = init.parent.relative_to(ROOT / folder)
            on_disk.add(".".join([name, *rel.parts]))
    assert on_disk - declared == set(), f"add these to [tool.setuptools] packages: {sorted(on_disk - declared)}"
    assert declared - on_disk == set(), f"declared but missing on disk: {sorted(declared - on_disk)}"


def test_lazy_subpackages_match_all():
    import manipgraph as mg

    for name in mg.__all__:
        assert getattr(mg, name) is not None
