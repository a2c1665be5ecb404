"""The contact graph and the centre of mass of an assembly (``cam.structure``) and the
refusals of ``make_cam``'s checks when they fail."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from springcam.cam.structure import check_structure
from springcam.errors import LayoutError

from .test_holders import PROFILE, build, cone_case, two_hills_case


@pytest.fixture(scope="module")
def hills():
    shape, springs = two_hills_case()
    return springs, build(shape, springs)


def test_joints_and_notches_connect_every_part(hills):
    springs, holders = hills
    st = check_structure(holders, springs, strip_thickness=PROFILE.thickness_mm)
    assert st.connected and st.components[0] == tuple(sorted(
        [s.id for s in springs.sub_springs] + [p.id for p in holders.pieces]))
    assert st.edges == len({(c.sub_spring_id, c.holder_id) for c in holders.contacts}) + \
        len({(j.a, j.b) for j in holders.joints})


def test_without_the_slots_the_structure_falls_apart(hills):
    from springcam import pipeline

    springs, holders = hills
    # no slots, and no plate that holds both hills: each hill is a structure of its own
    shared = {p.id for p in holders.pieces if len(p.spring_ids) > 1}
    loose = dataclasses.replace(
        holders, joints=(),
        contacts=tuple(c for c in holders.contacts if c.holder_id not in shared))
    st = check_structure(loose, springs, strip_thickness=PROFILE.thickness_mm)
    assert not st.connected and len(st.components) >= 2
    groups = [{x for x in c if x.startswith("S")} for c in st.components]
    assert {"S1.1"} in groups or not any("S1.1" in g and "S2.1" in g for g in groups)
    with pytest.raises(LayoutError, match="do not join every part"):
        pipeline._assembly_checks(holders.parts, loose, springs, PROFILE, PROFILE)


def test_centre_of_mass_and_support(hills):
    springs, holders = hills
    st = check_structure(holders, springs, strip_thickness=PROFILE.thickness_mm)
    # symmetric hills: the centre of mass is on the symmetry plane x = 0, over the base
    assert abs(st.centre_of_mass[0]) < 1.0 and st.stands and st.margin_mm > 1.0
    assert st.support and st.support_area_mm2 > 0


def test_an_object_whose_weight_hangs_outside_its_foot_tips_over():
    """Two plates of the cone: one on the table, the other (as heavy) held 500 mm to the
    side and 400 mm up: the centre of mass is far outside the first plate's foot."""
    from springcam import pipeline
    from springcam.geometry.model import SpringSet

    shape, springs = cone_case()
    holders = build(shape, springs)
    none = SpringSet(springs=(), d=springs.d, g=springs.g, h=springs.h, a_min=springs.a_min)
    a, b = holders.pieces[:2]
    pl = dataclasses.replace(b.placement, origin=b.placement.origin + np.array([500.0, 0, 400.0]))
    hung = dataclasses.replace(holders, pieces=(a, dataclasses.replace(b, placement=pl)),
                               contacts=(), joints=())
    st = check_structure(hung, none, strip_thickness=PROFILE.thickness_mm)
    assert st.support == (a.id,) and not st.stands and st.margin_mm < -100.0
    assert st.centre_of_mass[0] > 100.0
    both = dataclasses.replace(holders, pieces=(a, b), contacts=(), joints=())
    st = check_structure(both, none, strip_thickness=PROFILE.thickness_mm)
    assert set(st.support) == {a.id, b.id} and st.stands
    tipped = dataclasses.replace(hung, joints=(dataclasses.replace(holders.joints[0], a=a.id,
                                                                   b=b.id),))
    with pytest.raises(LayoutError, match="tip over"):
        pipeline._assembly_checks(tipped.parts[:2], tipped, none, PROFILE, PROFILE)


def test_flat_feet_widen_the_stance():
    """feet="all" (make_cam's repair for an object that would tip over): every plate ends
    in a flat foot on the table, so the support polygon grows."""
    shape, springs = cone_case()
    low = build(shape, springs)
    wide = build(shape, springs, feet="all")
    a = check_structure(low, springs, strip_thickness=PROFILE.thickness_mm)
    b = check_structure(wide, springs, strip_thickness=PROFILE.thickness_mm)
    assert wide.feet == "all" and b.stands
    assert b.support_area_mm2 > 10 * max(a.support_area_mm2, 1.0)
    for piece in wide.pieces:
        zmin = piece.polygon.bounds[1]
        bottom = piece.polygon.intersection(
            __import__("shapely").geometry.box(-1e3, zmin, 1e3, zmin + 1e-6))
        assert bottom.length > 10.0 or bottom.area > 0  # a flat edge, not a point
    with pytest.raises(Exception, match="feet"):
        build(shape, springs, feet="some")


def test_the_footed_stand_in_stands_as_the_footed_build_does():
    """``holders.footed`` (how ``make_cam`` picks a foot height without building each):
    its stance and margin are those of the plates built with that foot."""
    from springcam.cam.holders import footed

    shape, springs = cone_case()
    low = build(shape, springs)
    t = PROFILE.thickness_mm
    for h in (2.0 * t, 5.0 * t, 20.0 * t):
        real = check_structure(build(shape, springs, feet="all", foot_mm=h), springs,
                               strip_thickness=t)
        guess = check_structure(footed(low, shape, springs, strip_thickness=t, foot_mm=h),
                                springs, strip_thickness=t)
        assert guess.margin_mm == pytest.approx(real.margin_mm, abs=0.5)
        assert guess.support_area_mm2 == pytest.approx(real.support_area_mm2, rel=0.05)
        assert guess.stands == real.stands
    plain = check_structure(low, springs, strip_thickness=t)
    assert guess.support_area_mm2 > 10 * max(plain.support_area_mm2, 1.0)
