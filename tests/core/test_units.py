import numpy as np

from manipgraph import units


def test_converters_are_exact_inverses():
    assert units.mm(57.0) == 0.057
    assert units.cm(3.39) == 0.0339
    assert np.isclose(units.deg(180.0), np.pi)
    assert np.isclose(units.to_deg(units.deg(15.0)), 15.0)
    assert np.isclose(units.to_mm(units.mm(9.5)), 9.5)
    assert np.isclose(units.to_cm(0.0054), 0.54)


def test_arrays_stay_arrays_and_scalars_stay_floats():
    out = units.mm([1.0, 2.0])
    assert isinstance(out, np.ndarray) and np.allclose(out, [0.001, 0.002])
    assert isinstance(units.deg(1.0), float)
