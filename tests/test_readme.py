"""The README's example runs as written (its own asserts check the numbers)."""

import re
from pathlib import Path


def test_readme_example_runs():
    text = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert len(blocks) == 1, "the README should hold exactly one python example"
    namespace: dict = {}
    exec(compile(blocks[0], "README.md", "exec"), namespace)
    assert "est" in namespace


def test_readme_cli_overrides_name_real_config_keys():
    from manipgraph.scenarios import registry
    from manipgraph.scenarios.config import build_config

    text = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    runs = re.findall(r"manipgraph run (\w+)([^\n#]*)", text)
    assert runs, "the README shows how to run a scenario"
    for scenario, args in runs:
        sets = re.findall(r"--set (\S+)", args)
        build_config(registry.get(scenario).config_cls, {}, sets)  # raises ConfigError on a stale key
