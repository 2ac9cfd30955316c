"""The template matcher (the in-hand RGB+GelSight paper): encoders, cosine matching, coarse-to-fine, bad input."""

import numpy as np
import pytest

import manipgraph.objects as objects
from manipgraph.errors import ConfigError, MeasurementError
from manipgraph.frontends.template import (
    TemplateMatcher,
    fit_autoencoder,
    load_encoders,
    pca_encoders,
    save_encoders,
)
from manipgraph.records import SilhouetteMask, TactileDepthImage
from manipgraph.sim import templates

BAR = templates.GraspFamily((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), 0.015, np.pi)


def blobs(rng, n, shape):
    """Random filled rectangles (N, H, W) in {0, 1}."""
    out = np.zeros((n, *shape), dtype=np.float32)
    for img in out:
        r0, c0 = rng.integers(0, shape[0] - 4), rng.integers(0, shape[1] - 4)
        img[r0:r0 + rng.integers(3, shape[0] - r0 + 1), c0:c0 + rng.integers(3, shape[1] - c0 + 1)] = 1.0
    return out


def test_autoencoder_is_deterministic_and_round_trips(rng, tmp_path):
    x = blobs(rng, 32, (12, 16))
    a = fit_autoencoder(x, x, seed=3, epochs=15, lr=1e-2)
    b = fit_autoencoder(x, x, seed=3, epochs=15, lr=1e-2)
    for pa, pb in zip(a.net.parameters(), b.net.parameters()):
        assert np.array_equal(pa.detach().numpy(), pb.detach().numpy())
    assert a.encode(x).shape == (32, 8 * 3 * 4)
    # The reconstruction beats the best constant image (the mean) by a wide margin.
    mse = np.mean((a.reconstruct(x) - x) ** 2)
    assert mse < 0.5 * np.mean((x - x.mean(axis=0)) ** 2)
    # Save / load gives the same features.
    path = save_encoders({"mask": a}, tmp_path / "enc.pt", {"note": "test"})
    assert np.allclose(load_encoders(path)["mask"].encode(x[:5]), a.encode(x[:5]))


def test_shipped_encoders_fit_the_rig(inhand_rig):
    enc = load_encoders()
    cam, pad = inhand_rig.cameras[0], inhand_rig.pads[0]
    assert enc["mask"].encode(np.zeros((1, *cam.shape))).shape == (1, 1152)  # the thesis's 16 × 9 × 8
    assert enc["depth"].encode(np.zeros((1, *pad.shape))).shape[0] == 1


@pytest.fixture(scope="module")
def bar_bank(inhand_rig):
    model = objects.get("two_cubes_handle")
    params = np.array([[th, s, 0.0, 4e-4] for th in np.radians([0.0, 10.0, 20.0, 160.0, 170.0])
                       for s in (-0.02, 0.0, 0.02)])
    return model, templates.render_bank(model, inhand_rig, BAR, params)


def observation_of(rig, bank, i):
    obs = {}
    for cam in rig.cameras:
        m = bank.images[cam.name][i] > 0.5
        obs[cam.name] = SilhouetteMask(mask=m, K=cam.K) if m.any() else None
    for pad in rig.pads:
        obs[pad.name] = TactileDepthImage(depth=bank.images[pad.name][i] * pad.max_depth, pixel_pitch=pad.pixel_pitch,
                                          max_depth=pad.max_depth, sensor=pad.name)
    return obs


@pytest.mark.parametrize("encoder", ["pca", "learned"])
def test_matcher_finds_a_template_pose(inhand_rig, bar_bank, encoder):
    model, bank = bar_bank
    enc = pca_encoders(bank) if encoder == "pca" else load_encoders()
    matcher = TemplateMatcher(bank, enc, model.symmetry)
    assert len(bank) == 15
    for i in (2, 7, len(bank) - 1):
        best = matcher.match(observation_of(inhand_rig, bank, i), k=3)
        assert np.allclose(best[0].M_T_O.matrix(), bank.G_T_O[i], atol=1e-9)
        assert best[0].score == pytest.approx(1.0, abs=1e-6)
        assert len(best) == 3 and best[0].score >= best[1].score >= best[2].score


def test_fine_stage_moves_towards_an_off_grid_pose(inhand_rig, bar_bank):
    model, bank = bar_bank
    truth = np.array([np.radians(14.0), 0.007, 0.0, 4e-4])
    seen = templates.render_bank(model, inhand_rig, BAR, truth[None])
    obs = observation_of(inhand_rig, seen, 0)
    matcher = TemplateMatcher(bank, pca_encoders(bank), model.symmetry)
    render = templates.bank_renderer(model, inhand_rig, BAR)
    coarse = matcher.match(obs, k=1)[0]
    fine = matcher.match(obs, k=1, refine=render, fine_steps=(np.radians(2.0), 0.002, 0.0, 0.0), fine_window=4)[0]
    truth_T = seen.G_T_O[0]

    def err(h):
        return np.linalg.norm(h.M_T_O.matrix()[:3, 3] - truth_T[:3, 3])

    assert err(fine) < err(coarse)
    assert fine.score > coarse.score


def test_bad_input_is_refused_by_name(inhand_rig, bar_bank):
    model, bank = bar_bank
    matcher = TemplateMatcher(bank, pca_encoders(bank), model.symmetry)
    obs = observation_of(inhand_rig, bank, 4)
    cam, pad = inhand_rig.cameras[0], inhand_rig.pads[0]
    with pytest.raises(MeasurementError, match="no pixel is set"):  # an empty mask: pass None instead
        SilhouetteMask(mask=np.zeros(cam.shape, dtype=bool), K=cam.K)
    with pytest.raises(MeasurementError, match="palm_camera_1.*template"):
        matcher.match({**obs, cam.name: SilhouetteMask(mask=np.ones((10, 10), dtype=bool), K=cam.K)})
    nan = np.zeros(pad.shape)
    nan[3, 4] = np.nan
    with pytest.raises(MeasurementError, match="NaN"):
        TactileDepthImage(depth=nan, pixel_pitch=pad.pixel_pitch, max_depth=pad.max_depth)
    with pytest.raises(MeasurementError, match="gelsight_left.*missing"):
        matcher.match({k: v for k, v in obs.items() if k != pad.name})
    with pytest.raises(MeasurementError, match="gelsight_left.*depth image"):
        matcher.match({**obs, pad.name: None})
    with pytest.raises(ConfigError, match="sensors"):
        TemplateMatcher(bank, pca_encoders(bank), model.symmetry, sensors=["palm_camera_3"])


def test_bank_is_cached_on_disk(inhand_rig, tmp_path):
    model = objects.get("two_cubes_handle")
    grid = templates.TemplateGrid((0.0, 0.5, 0.5), (0.0, 0.0, 1.0), (0.0, 0.0, 1.0), (4e-4, 4e-4, 1.0))
    first = templates.build_bank(model, inhand_rig, BAR, grid, directory=tmp_path)
    assert len(list(tmp_path.glob("*.npz"))) == 1
    second = templates.build_bank(model, inhand_rig, BAR, grid, directory=tmp_path)
    assert np.array_equal(first.params, second.params)
    for name in first.images:
        assert np.allclose(first.images[name], second.images[name], atol=1e-3)
