"""The HDF5 layout has one owner: pipeline.store's LAYOUT table, which the README shows and every write obeys."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline import store as st


def test_layout_names_are_unique_and_documented():
    keys = [(i.where, i.name, i.attr) for i in st.LAYOUT]
    assert len(keys) == len(set(keys))
    for i in st.LAYOUT:
        assert i.description, i
        assert bool(i.shape) != i.attr, i  # datasets have a shape, attributes do not


def test_writes_outside_the_layout_are_refused(tmp_path):
    with st.Store.create(tmp_path / "r.h5", config={"a": 1}, frames=["f0.tif", "f1.tif"]) as s:
        with pytest.raises(KeyError, match="not in pipeline.store.LAYOUT"):
            s.set_attrs(bogus=1)
        g = s.f.create_group("tracks")
        with pytest.raises(KeyError, match="not in pipeline.store.LAYOUT"):
            st._put(g, "velocity", np.zeros(3))
        ds = st._put(g, "zncc", np.ones((2, 3)))
        item = next(i for i in st.LAYOUT if i.where == "/tracks" and i.name == "zncc")
        assert ds.attrs["units"] == item.units and ds.attrs["description"] == item.description
    with st.Store(tmp_path / "r.h5") as s:  # read-only
        assert s.attrs["n_frames"] == 2 and s.config == {"a": 1} and not s.tracked


def test_templates_of_concrete_paths():
    assert st._template("/frames/00012/particles/0003") == st.FIELDS
    assert st._template("/particles/points/0007") == "/particles/points/NNNN"
    assert st._template("/fits/jamming") == st.FIT
    assert st._template("/frames/00001/observables") == st.OBSERVABLES
