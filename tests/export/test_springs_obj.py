"""springs.obj: one object per sub-spring, round-trips through a reader."""

from __future__ import annotations

import numpy as np

from springcam.export.springs_obj import read_springs_obj, springs_obj
from springcam.geometry.shapes import layered_revolution
from springcam.geometry.springs import as_cone_shape, make_springs
from springcam.params import spring_params


def test_objects_round_trip_and_trimesh_reads_them():
    shape = as_cone_shape(layered_revolution(lambda z: 20 + 30 * np.abs(z / 60 - 1), slices=31))
    springs = make_springs(shape, spring_params(a_min=0.4))
    text = springs_obj(springs)
    assert text.count("\no ") == len(springs.sub_springs) == 2
    objs = read_springs_obj(text)
    assert list(objs) == [s.id for s in springs.sub_springs]
    for sub in springs.sub_springs:
        np.testing.assert_allclose(objs[sub.id], sub.points, atol=1e-4)
    assert sum(line.startswith("l ") for line in text.splitlines()) == 2
