"""The README's example runs as written (its own asserts check the numbers)."""

import re
from pathlib import Path


def _python_blocks() -> list[str]:
    text = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    return re.findall(r"```python\n(.*?)```", text, flags=re.S)


def test_readme_examples_are_the_graph_and_the_scene():
    blocks = _python_blocks()
    assert len(blocks) == 2, "the README holds two python examples: a graph by hand and the scene simulator"
    assert len(blocks[1].strip().splitlines()) <= 12  # a user's own object in about ten lines


def test_readme_example_runs():
    namespace: dict = {}
    exec(compile(_python_blocks()[0], "README.md", "exec"), namespace)
    assert "est" in namespace


def test_readme_scene_example_runs():
    namespace: dict = {}
    exec(compile(_python_blocks()[1], "README.md", "exec"), namespace)
    assert namespace["frame"].gelsight[0].correlation_length > 0.0


def test_readme_cli_overrides_name_real_config_keys():
    from manipgraph.scenarios import registry
    from manipgraph.scenarios.config import build_config

    text = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    runs = re.findall(r"manipgraph run (\w+)([^\n#]*)", text)
    assert runs, "the README shows how to run a scenario"
    for scenario, args in runs:
        sets = re.findall(r"--set (\S+)", args)
        build_config(registry.get(scenario).config_cls, {}, sets)  # raises ConfigError on a stale key


def test_own_robot_example_runs():
    """docs/own-robot.md: a user's own URDF robot (pybullet's xArm6 with its gripper) tracked online over five
    steps; the block's own asserts check the NEES and the grasp axis' σ at every step."""
    text = (Path(__file__).resolve().parents[1] / "docs" / "own-robot.md").read_text()
    (block,) = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    namespace: dict = {}
    exec(compile(block, "docs/own-robot.md", "exec"), namespace)
    assert namespace["t"] == 4
