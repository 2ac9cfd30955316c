"""Property tests of the conversion path (hypothesis): wherever a non-finite value sits in any record's array,
the error names the field and the index; any point cloud or position given in millimetres is refused as such."""

import re

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from manipgraph import records as R
from manipgraph.errors import MeasurementError
from tests.faults.catalogue import ARRAY_FIELDS, VALID

#: Length fields and a valid value of each at the millimetre scale's edge: ×1000 must be refused.
LENGTHS = [(R.CentroidObservation, "p_C", (3,), 0.2), (R.TouchedCentroid, "p_W", (3,), 0.2),
           (R.ContactPoints, "p_S", (3, 3), 0.05), (R.TactilePatch, "p_S", (3, 3), 0.05),
           (R.ProximityBeams, "origin_S", (2, 3), 0.05)]


@settings(max_examples=60, deadline=None)
@given(field=st.sampled_from(ARRAY_FIELDS), bad=st.sampled_from([np.nan, np.inf, -np.inf]), data=st.data())
def test_a_non_finite_entry_anywhere_is_named_with_its_field_and_index(field, bad, data):
    cls, name = field
    kwargs = VALID[cls]()
    arr = np.array(kwargs[name], dtype=float)
    index = tuple(data.draw(st.integers(0, n - 1)) for n in arr.shape)
    arr[index] = bad
    with pytest.raises(MeasurementError) as info:
        cls(**{**kwargs, name: arr})
    assert re.search(rf"\b{name}\b", str(info.value))
    assert "NaN or inf" in str(info.value) and f"index {index}" in str(info.value)


@settings(max_examples=60, deadline=None)
@given(case=st.sampled_from(LENGTHS), seed=st.integers(0, 2 ** 32 - 1))
def test_lengths_in_millimetres_are_refused_with_the_converter(case, seed):
    cls, name, shape, size = case
    rng = np.random.default_rng(seed)
    metres = rng.uniform(size / 2, size, shape) * rng.choice([-1.0, 1.0], shape)  # every |value| ≥ size / 2
    kwargs = VALID[cls]()
    cls(**{**kwargs, name: metres})  # in metres: accepted
    with pytest.raises(MeasurementError, match=rf"{name}: magnitude .* millimetres; convert with manipgraph\.units\.mm"):
        cls(**{**kwargs, name: metres * 1e3})  # the same in millimetres: ≥ 25 where ≤ 1 (local) or 20 (scene)
