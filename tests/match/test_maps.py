"""Tests for ud2e.match.maps: per-vertex attributes travel through a vertex map, any dtype and trailing shape."""

import numpy as np
import pytest

from ud2e.match.maps import carry_attributes


def test_labels_colours_and_uvs_follow_the_map():
    vertex_map = np.array([2, 0, 0, 1])
    labels = np.array([7, 8, 9])
    colours = np.arange(9, dtype=np.uint8).reshape(3, 3)
    uvs = np.array([[0.0, 0.1], [0.2, 0.3], [0.4, 0.5]])
    np.testing.assert_array_equal(carry_attributes(labels, vertex_map), [9, 7, 7, 8])
    out = carry_attributes(colours, vertex_map)
    assert out.dtype == np.uint8 and out.shape == (4, 3)
    np.testing.assert_array_equal(carry_attributes(uvs, vertex_map)[0], uvs[2])
    out[0] = 0
    assert colours[2, 0] == 6  # a new array: the input is never written


def test_a_bad_map_is_refused():
    with pytest.raises(ValueError, match="has 3 rows, but the map points at vertex 3"):
        carry_attributes(np.zeros(3), np.array([0, 3]))
    with pytest.raises(ValueError, match="1-D integer array"):
        carry_attributes(np.zeros(3), np.array([0.5]))
