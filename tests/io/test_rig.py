"""Rig files: the shipped examples load; a typo, a missing unit or a duplicate topic is a ConfigError naming it."""

from pathlib import Path

import pytest

from manipgraph.errors import ConfigError
from manipgraph.io import rig as rig_file

RIGS = Path(__file__).resolve().parents[2] / "examples" / "rigs"


@pytest.mark.parametrize("name", ["can.yaml", "rubiks.yaml", "calibration.toml"])
def test_example_rigs_load(name):
    rig = rig_file.load(RIGS / name)
    assert rig.topics() and rig.object_model() is not None


def _can():
    return rig_file.load(RIGS / "can.yaml").model_dump(mode="json", exclude_none=True)


def test_a_typo_names_the_key():
    data = _can()
    data["tactile"][0]["pixel_pich"] = data["tactile"][0].pop("pixel_pitch")
    with pytest.raises(ConfigError, match=r"tactile\.0\.pixel_pich: unknown key; TactileSpec takes .*pixel_pitch") as err:
        rig_file.parse(data)
    assert "tactile.0.pixel_pitch" in str(err.value)  # the key it should have been is missing, and said so


def test_unknown_top_level_key_and_bad_policy_value():
    with pytest.raises(ConfigError, match="sensors"):
        rig_file.parse({**_can(), "sensors": []})
    with pytest.raises(ConfigError, match="policy.missing_frame"):
        rig_file.parse({**_can(), "policy": {"missing_frame": "ignore"}})


def test_a_mesh_path_is_relative_to_the_rig_file(tmp_path):
    import trimesh

    trimesh.creation.box((40.0, 40.0, 40.0)).export(tmp_path / "box.stl")
    (tmp_path / "rig.yaml").write_text("object: {mesh: box.stl, unit: mm}\n")
    model = rig_file.load(tmp_path / "rig.yaml").object_model()
    assert abs(float(model.sdf([[0.0, 0.0, 0.0]])[0]) + 0.02) < 1e-3  # 40 mm box: 20 mm deep at its centre
    with pytest.raises(ConfigError, match="source"):
        rig_file.parse({"object": {"name": "rubiks_cube"}, "source": "x"})


def test_mesh_needs_its_unit_and_one_source():
    with pytest.raises(ConfigError, match="object.unit is required"):
        rig_file.parse({**_can(), "object": {"mesh": "cube.stl"}})
    with pytest.raises(ConfigError, match="exactly one"):
        rig_file.parse({**_can(), "object": {"name": "rubiks_cube", "mesh": "cube.stl", "unit": "mm"}})


def test_a_topic_used_twice_is_refused():
    data = _can()
    data["tactile"][0]["pose_topic"] = data["cameras"][0]["topic"]
    with pytest.raises(ConfigError, match="topics must be distinct"):
        rig_file.parse(data)


def test_a_millimetre_pitch_is_out_of_range(tmp_path):
    path = tmp_path / "rig.toml"
    path.write_text('[object]\nname = "tomato_soup_can"\n[[tactile]]\nname = "g"\ntopic = "/d"\npose_topic = "/p"\n'
                    "pixel_pitch = 0.232\nmax_depth = 0.0015\ndepth_sigma = 2e-5\npatch_sigma = 1e-4\n")
    with pytest.raises(ConfigError, match=r"tactile\.0\.pixel_pitch"):
        rig_file.load(path)


def test_a_grasp_rig_checks_its_cross_references():
    data = rig_file.load(RIGS / "rubiks.yaml").model_dump(mode="json", exclude_none=True)
    with pytest.raises(ConfigError, match=r"arms\.0\.joints: no joints entry named 'left_hand'"):
        rig_file.parse({**data, "arms": [dict(data["arms"][0], joints="left_hand"), data["arms"][1]]})
    with pytest.raises(ConfigError, match=r"arms\.1\.tof: needs a ranges entry named 'left_tof' with mount_frame "
                                          "'right_gripper'"):
        rig_file.parse({**data, "arms": [data["arms"][0], dict(data["arms"][1], tof="left_tof")]})
    with pytest.raises(ConfigError, match="grasps: a grasp-sequence rig needs `robot`"):
        rig_file.parse({k: v for k, v in data.items() if k != "robot"})
    with pytest.raises(ConfigError, match="cameras and tactile entries would be ignored"):
        rig_file.parse({**data, "cameras": [{"name": "c", "topic": "/c", "frame": "c"}]})
    with pytest.raises(ConfigError, match=r"grasps\.pickup_sigma"):
        rig_file.parse({**data, "grasps": {**data["grasps"], "pickup_sigma": 2.0}})  # mm given as m
    with pytest.raises(ConfigError, match=r"motion\.model"):
        rig_file.parse({**_can(), "motion": {"model": "constant_velocity"}})


def test_the_estimator_keys_apply_on_top_of_the_rig_kinds_default():
    """A detection rig starts from DETECTION_ESTIMATOR, a grasp rig from GRASP_ESTIMATOR; the keys a rig (or
    ``--set``) gives change only themselves, and a bad kind is a ConfigError naming the key."""
    data = _can()
    data.pop("estimator")
    assert rig_file.parse(data).estimator == rig_file.DETECTION_ESTIMATOR
    assert rig_file.load(RIGS / "rubiks.yaml").estimator == rig_file.GRASP_ESTIMATOR
    switched = rig_file.parse({**data, "estimator": {"kind": "fixed_lag"}}).estimator
    assert switched.kind == "fixed_lag" and switched.smoother == "dogleg" and switched.batch.max_iterations == 50
    grasp = rig_file.load(RIGS / "rubiks.yaml", ["estimator.kind=ekf", "estimator.filter.new_sigma_scale=2"])
    assert grasp.estimator.kind == "ekf" and grasp.estimator.filter.new_sigma_scale == 2.0
    assert grasp.estimator.isam2 == rig_file.GRASP_ESTIMATOR.isam2
    with pytest.raises(ConfigError, match=r"estimator\.kind"):
        rig_file.load(RIGS / "can.yaml", ["estimator.kind=kalman"])


def test_the_reference_page_is_current():
    """docs/rig.md is the generated reference; regenerate it with `manipgraph rig --schema > docs/rig.md`."""
    page = (RIGS.parents[1] / "docs" / "rig.md").read_text()
    assert page.strip() == rig_file.reference().strip()


def test_the_reference_names_every_key_of_every_section():
    text = rig_file.reference()
    for model in (rig_file.Rig, rig_file.CameraSpec, rig_file.MotionSpec, rig_file.Policy, rig_file.GraspsSpec):
        assert f"## {model.__name__}" in text
        for name, field in model.model_fields.items():
            assert f"| `{name}` |" in text and field.description, (model.__name__, name)
    assert "| `gate` | number \\| null | `1e-06` |" in text  # type and default as a rig file writes them


def test_an_unknown_key_lists_the_keys_its_section_takes():
    data = _can()
    data["cameras"][0]["gaet"] = 1e-6
    with pytest.raises(ConfigError, match=r"cameras\.0\.gaet: unknown key; CameraSpec takes gate, kernel, kernel_k, "
                                          r"name, topic, frame, extrinsic, extrinsic_sigma"):
        rig_file.parse(data)
    with pytest.raises(ConfigError, match=r"solvr: unknown key; the rig takes object, world_frame, cameras"):
        rig_file.parse({**_can(), "solvr": {}})
    with pytest.raises(ConfigError, match=r"motion: 'constant_pose' is not a section; give a mapping of model, "
                                          r"sigma_rot, sigma_trans"):
        rig_file.parse({**_can(), "motion": "constant_pose"})


def test_cli_rig_schema_prints_the_reference(capsys, monkeypatch):
    import sys

    from manipgraph.cli import main

    monkeypatch.setattr(sys, "argv", ["manipgraph", "rig", "--schema"])
    main()
    assert capsys.readouterr().out.strip() == rig_file.reference().strip()
