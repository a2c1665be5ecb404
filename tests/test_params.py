"""Spring parameters: the relation a_min = (d+g)/√((d+g)² + h²) and its validation."""

from __future__ import annotations

import math

import pytest

from springcam.errors import InputError
from springcam.params import DEFAULT_A_MIN, SpringParams, load_profile, spring_params


def relation(p: SpringParams) -> float:
    return (p.d + p.g) / math.hypot(p.d + p.g, p.h)


def test_g_and_d_default_from_profile():
    prof = load_profile("plywood-3mm")
    p = spring_params(h=20.0, profile="plywood-3mm")
    assert p.g == pytest.approx(prof.kerf_mm + prof.min_web_mm)
    assert p.d == prof.min_strip_width_mm
    assert p.a_min == pytest.approx(relation(p))
    assert p.profile == "plywood-3mm"


def test_defaults_without_h_or_a_min():
    p = spring_params()
    assert p.a_min == DEFAULT_A_MIN and p.h > 0 and p.a_min == pytest.approx(relation(p))


@pytest.mark.parametrize(
    "given",
    [dict(d=2.5, h=12.0), dict(d=2.0, a_min=0.2), dict(h=15.0, a_min=0.3), dict(d=3.0, g=1.0, h=9.0)],
)
def test_any_two_fix_the_third_and_round_trip(given):
    p = spring_params(**given)
    assert p.a_min == pytest.approx(relation(p), rel=1e-12)
    # feed back every pair: the same triple comes out
    for pair in (("d", "h"), ("d", "a_min"), ("h", "a_min")):
        q = spring_params(g=p.g, **{k: getattr(p, k) for k in pair})
        assert (q.d, q.h, q.a_min) == pytest.approx((p.d, p.h, p.a_min), rel=1e-9)
    # and all three at once is consistent
    spring_params(d=p.d, g=p.g, h=p.h, a_min=p.a_min)


def test_local_h_is_inverse_of_relation():
    p = spring_params(h=20.0)
    assert p.local_h(p.a_min) == pytest.approx(p.h)
    assert p.local_h(0.5) < p.h  # flatter layer → windings may come closer
    assert p.pitch == p.d + p.g


@pytest.mark.parametrize(
    "kwargs,words",
    [
        (dict(d=0.5, h=10.0), "min strip width"),
        (dict(g=0.1, h=10.0), r"kerf \+ min web"),
        (dict(a_min=0.0), r"a_min .* in \(0, 1\)"),
        (dict(a_min=1.0), r"a_min .* in \(0, 1\)"),
        (dict(a_min=-0.2), r"a_min .* in \(0, 1\)"),
        (dict(d=2.0, h=10.0, a_min=0.9), "give only two"),
        (dict(h=-3.0), r"h -3 is out of range; give a number in \(0, 10000\] mm"),
        (dict(h=1.0, a_min=0.1), "no strip width"),
        (dict(h=5.0, a_min=0.3), "min strip width"),
        (dict(profile="no-such-material"), "unknown profile"),
    ],
)
def test_invalid_values_are_one_line_input_errors(kwargs, words):
    with pytest.raises(InputError, match=words) as exc:
        spring_params(**kwargs)
    assert "\n" not in str(exc.value)


def test_frozen():
    p = spring_params(h=20.0)
    with pytest.raises(AttributeError):
        p.h = 3.0  # type: ignore[misc]
