import itertools

import numpy as np
import pytest

from springcam.errors import InputError
from springcam.geometry import segmentation as S
from springcam.geometry.axis import spring_frame
from springcam.geometry.model import InputMesh
from springcam.geometry.shapes import layered_revolution


def brute_force(w, pairs, cones):
    """Best mismatch over all 2^n assignments with ≤ K−1 switches (vectorised)."""
    n = len(w)
    pairs = S._unique_pairs(pairs, n)
    f = np.array(list(itertools.product((1, -1), repeat=n)))
    switches = (f[:, pairs[:, 0]] != f[:, pairs[:, 1]]).sum(axis=1) if len(pairs) else np.zeros(len(f))
    return float((-(f @ w))[switches <= cones - 1].min())


def chain(n):
    return np.column_stack([np.arange(n - 1), np.arange(1, n)]).reshape(-1, 2)


def random_tree(rng, n):
    return np.array([[rng.integers(0, i), i] for i in range(1, n)], dtype=np.int64).reshape(-1, 2)


@pytest.mark.parametrize("seed", range(4))
def test_chain_dp_agrees_with_highs_and_brute_force(seed):
    rng = np.random.default_rng(seed)
    for _ in range(15):
        n = int(rng.integers(1, 11))
        k = int(rng.integers(1, 5))
        w = rng.normal(size=n)
        f_dp, m_dp, s_dp = S.segment_chain(w, cones=k)
        f_hi, m_hi, s_hi = S.segment_graph(w, chain(n), cones=k)
        assert m_dp == pytest.approx(m_hi, abs=1e-9)
        assert m_dp == pytest.approx(brute_force(w, chain(n), k), abs=1e-9)
        assert s_dp <= k - 1 and s_hi <= k - 1
        assert m_dp == pytest.approx(-f_dp @ w) and s_dp == np.count_nonzero(np.diff(f_dp))
        assert set(np.unique(f_dp)) <= {-1, 1}


def test_chain_dp_agrees_with_highs_on_long_chains():
    rng = np.random.default_rng(7)
    for n, k in ((30, 4), (120, 4), (60, 2), (90, 7)):
        w = rng.normal(size=n) / n
        m_dp = S.segment_chain(w, cones=k)[1]
        m_hi = S.segment_graph(w, chain(n), cones=k)[1]
        assert m_dp == pytest.approx(m_hi, abs=1e-9)


@pytest.mark.parametrize("seed", range(3))
def test_tree_dp_and_highs_agree_on_random_graphs(seed):
    rng = np.random.default_rng(100 + seed)
    for _ in range(12):
        n = int(rng.integers(2, 11))
        k = int(rng.integers(1, 5))
        w = rng.normal(size=n)
        tree = random_tree(rng, n)
        exact = brute_force(w, tree, k)
        assert S.segment_tree(w, tree, cones=k)[1] == pytest.approx(exact, abs=1e-9)
        assert S.segment_graph(w, tree, cones=k)[1] == pytest.approx(exact, abs=1e-9)
        cyclic = np.vstack([tree, rng.integers(0, n, size=(3, 2))])
        exact = brute_force(w, cyclic, k)
        f, m, s = S.solve(w, cyclic, cones=k)
        assert m == pytest.approx(exact, abs=1e-9) and s <= k - 1
        assert S.segment_graph(w, cyclic, cones=k)[1] == pytest.approx(exact, abs=1e-9)


@pytest.mark.parametrize("seed", range(3))
def test_the_cycle_dp_agrees_with_highs_and_brute_force(seed):
    """A graph with up to CYCLIC_MAX cycles (a handle, a knot): tree DPs over the
    orientations of the left-out edges' ends give the exact optimum, as HiGHS does, with
    switches within the budget; more cycles are refused (HiGHS takes them)."""
    rng = np.random.default_rng(200 + seed)
    for _ in range(12):
        n = int(rng.integers(3, 12))
        k = int(rng.integers(1, 5))
        w = rng.normal(size=n)
        extra = rng.integers(0, n, size=(int(rng.integers(1, S.CYCLIC_MAX + 1)), 2))
        graph = np.vstack([random_tree(rng, n), extra])
        pairs = S._unique_pairs(graph, n)
        if len(pairs) - n + 1 > S.CYCLIC_MAX:
            continue
        exact = brute_force(w, graph, k)
        f, m, s = S.segment_cyclic(w, graph, cones=k)
        assert m == pytest.approx(exact, abs=1e-9)
        assert m == pytest.approx(-f @ w) and s == S.count_switches(f, pairs) <= k - 1
        assert S.segment_graph(w, graph, cones=k)[1] == pytest.approx(exact, abs=1e-9)
    ring = chain(8).tolist() + [[7, 0], [0, 4], [2, 6], [1, 5]]  # 5 independent cycles
    with pytest.raises(ValueError):
        S.segment_cyclic(np.ones(8), ring, cones=3)


def test_tree_dp_rejects_cycles_and_forests_work():
    with pytest.raises(ValueError):
        S.segment_tree(np.ones(3), [[0, 1], [1, 2], [2, 0]], cones=2)
    # two components: each picks its own sign for free
    f, m, s = S.segment_tree(np.array([1.0, 1.0, -1.0, -1.0]), [[0, 1], [2, 3]], cones=1)
    assert f.tolist() == [1, 1, -1, -1] and s == 0 and m == pytest.approx(-4.0)


def test_known_answers():
    w = np.array([-3.0, -1.0, 2.0, 0.5, -0.2, 4.0])
    # unconstrained: f = sign(w)
    f, m, s = S.segment_chain(w, cones=10)
    assert f.tolist() == [-1, -1, 1, 1, -1, 1] and m == pytest.approx(-np.abs(w).sum())
    # one cone: the sign of the total
    f, m, s = S.segment_chain(w, cones=1)
    assert s == 0 and f.tolist() == [1] * 6 and m == pytest.approx(-w.sum())
    # two cones: the best single split
    f, m, s = S.segment_chain(w, cones=2)
    assert f.tolist() == [-1, -1, 1, 1, 1, 1] and s == 1


def test_ties_prefer_fewer_switches():
    w = np.array([1.0, 0.0, 0.0, 1.0, 0.0])
    for solver in (lambda: S.segment_chain(w, cones=5), lambda: S.segment_graph(w, chain(5), cones=5)):
        f, m, s = solver()
        assert s == 0 and f.tolist() == [1] * 5


def test_bad_cones():
    for k in (0, -1, 2.5, "x"):
        with pytest.raises(InputError):
            S.segment_chain(np.ones(3), cones=k)


def test_branches_of_a_fork():
    #        4   5
    #        |   |
    #        2   3
    #         \ /
    #          1
    #          |
    #          0
    pairs = np.array([[0, 1], [1, 2], [1, 3], [2, 4], [3, 5]])
    br = S.branches(6, pairs)
    assert sorted(br) == [(0, 1), (2, 4), (3, 5)]
    assert sorted(i for b in br for i in b) == list(range(6))
    assert S.parts_lower_bound(np.array([1, 1, 1, 1, 1, 1]), br) == 3
    assert S.parts_lower_bound(np.array([-1, 1, 1, -1, 1, 1]), br) == 5


def test_merge_splits_branches():
    # two arms joining into one (an upside-down fork) and a plain chain above
    pairs = np.array([[0, 2], [1, 2], [2, 3], [3, 4]])
    assert sorted(S.branches(5, pairs)) == [(0,), (1,), (2, 3, 4)]


H = 120.0


def test_sphere_is_two_parts():
    sphere = layered_revolution(lambda z: np.sqrt(np.clip(60.0**2 - (z - 60.0) ** 2, 1e-6, None)), height=H)
    seg = S.segment(sphere, cones=4)
    assert seg.parts_lower_bound == 2 and seg.switches == 1 and len(seg.branches) == 1
    assert seg.f[0] == -1 and seg.f[-1] == 1  # expanding bottom, contracting top
    assert seg.mismatch < -0.45
    assert len(seg.end_caps) == 0  # poles, not flat caps


def _layered(shape, quick_layering, name, slices=30):
    mesh = shape(name)
    m = InputMesh(mesh.vertices, mesh.faces)
    frame = spring_frame(m, (0, 0, 1), height_mm=H)
    return quick_layering(frame.to_spring(m.vertices), m.faces, slices=slices)


def test_catalogue_known_answers(shape, quick_layering):
    # cone: one contracting cone (the flat base and top are end caps)
    seg = S.segment(_layered(shape, quick_layering, "cone"), cones=4)
    assert seg.parts_lower_bound == 1 and np.all(seg.f == 1)
    # hourglass: contracting below the waist, expanding above
    layered = _layered(shape, quick_layering, "hourglass")
    seg = S.segment(layered, cones=4)
    assert seg.parts_lower_bound == 2 and seg.switches == 1
    order = np.argsort(layered.layer_slab)
    assert seg.f[order[0]] == 1 and seg.f[order[-1]] == -1
    one = S.segment(layered, cones=1)
    assert one.parts_lower_bound == 1 and one.mismatch > seg.mismatch
    # sphere: expanding bottom half, contracting top half
    layered = _layered(shape, quick_layering, "sphere")
    seg = S.segment(layered, cones=4)
    assert seg.parts_lower_bound == 2
    order = np.argsort(layered.layer_slab)
    assert seg.f[order[0]] == -1 and seg.f[order[-1]] == 1


def test_two_hills_branch(shape, quick_layering):
    seg = S.segment(_layered(shape, quick_layering, "two_hills"), cones=4)
    assert len(seg.branches) == 3  # the slab, then one chain per hill
    assert seg.parts_lower_bound >= 3


def test_flat_end_caps_do_not_count(shape, quick_layering):
    cone = shape("cone")
    mesh = InputMesh(cone.vertices, cone.faces)
    frame = spring_frame(mesh, (0, 0, 1), height_mm=120.0)
    layered = quick_layering(frame.to_spring(mesh.vertices), mesh.faces, slices=30)
    seg = S.segment(layered, cones=4)
    assert seg.parts_lower_bound == 1 and seg.switches == 0
    assert np.all(seg.f == 1)
    caps = S.end_cap_faces(layered.vertices, layered.faces)
    assert caps.any() and set(seg.end_caps.tolist()) == set(np.nonzero(caps)[0].tolist())
    # the caps are horizontal faces at z = 0 and z = H
    z = layered.vertices[layered.faces[caps]][:, :, 2]
    assert np.allclose(np.ptp(z, axis=1), 0.0)
    # a closed surface has Σ A n_z = 0: the sides' Σ w balances the caps' signed Σ A n_z
    w, credit = S.layer_weights(layered.vertices, layered.faces, layered.face_layer, layered.n_layers)
    v, f = layered.vertices, layered.faces
    az = 0.5 * np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])[:, 2]
    area = 0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)
    assert w.sum() == pytest.approx(-az[caps].sum() / area.sum(), rel=1e-9)
    assert credit == pytest.approx(np.abs(az[caps]).sum() / area.sum(), rel=1e-9)
    assert seg.mismatch == pytest.approx(-w.sum() - credit)
    # face_f: caps keep their own orientation (f·n_z = +1), every other face its layer's f
    ff = seg.face_f(layered)
    assert (ff[caps] * np.sign(az[caps]) == 1).all()
    assert (ff[~caps] == seg.f[layered.face_layer[~caps]]).all()
    assert (ff[caps] == -1).any()  # the base faces down although its layer contracts


def test_segment_on_many_layers():
    layered = layered_revolution(lambda z: 30 + 10 * np.sin(z / 7.0), height=H, slices=120, sections=24)
    seg = S.segment(layered, cones=4)
    assert seg.switches <= 3 and len(seg.f) == 121


# --------------------------------------------------------------------------- caps


def test_forced_orientation_marks_bottom_and_top_caps():
    # 0 → 1 → 2, and 1 → 3 (a second top); 4 alone (no neighbours) is left free
    pairs = np.array([[0, 1], [1, 2], [1, 3]])
    forced = S.forced_orientation(5, pairs)
    assert forced.tolist() == [-1, 0, 1, 1, 0]
    # a layer holding an end-cap face (a flat base) is never forced
    face_layer = np.array([0, 0, 1, 2, 3])
    cap = np.array([True, False, False, False, False])
    assert S.forced_orientation(5, pairs, face_layer, cap).tolist() == [0, 0, 1, 1, 0]


def test_forced_orientation_turns_joins_of_two_loops_outwards():
    """A layer joining two outer loops below into one above must expand (its faces point
    down), one splitting a loop in two above must contract; a cap keeps its own sign, and a
    layer with two loops on both sides is left free (neither direction can be a graph)."""
    pairs = np.array([[0, 2], [1, 2], [2, 3], [2, 4], [7, 5], [5, 6]])
    below = np.array([1, 1, 2, 1, 1, 2, 2, 0])  # outer loops on each layer's lower side
    above = np.array([1, 1, 1, 2, 0, 2, 0, 1])
    forced = S.forced_orientation(8, pairs, loops=(below, above))
    assert forced[2] == -1  # two legs into a body
    assert forced[3] == 1  # a body into two horns
    assert forced[4] == 1  # a top cap, whatever its loops
    assert forced[5] == 0  # two loops on both sides
    assert forced[6] == 1  # a cap over two loops: still a cap
    assert S.forced_orientation(8, pairs)[2] == 0  # without the loops: free


def test_segment_turns_every_join_of_a_real_mesh_outwards(meshes_dir):
    """suzanne at K = 6 contracted the layer where an ear joins the head: no projection can
    keep that ear (it came apart, 4.8 % of the area). Every such join now expands."""
    from springcam.pipeline import analyze

    an = analyze(meshes_dir / "suzanne.obj", cones=6, largest_body=True)
    lay, seg = an.layered, an.segmentation
    below, above = S.outer_loops(lay)
    merges, splits = (below >= 2) & (above <= 1), (above >= 2) & (below <= 1)
    assert merges.any()
    assert np.all(seg.f[merges] == -1) and np.all(seg.f[splits] == 1)
    # the same solve without the joins held turns one of them the wrong way
    cap = np.zeros(len(lay.faces), bool)
    cap[seg.end_caps] = True
    w, _ = S.layer_weights(lay.vertices, lay.faces, lay.face_layer, lay.n_layers)
    free = S.forced_orientation(lay.n_layers, lay.layer_pairs, lay.face_layer, cap)
    f, *_ = S.solve_oriented(w, lay.layer_pairs, cones=6, forced=free)
    assert np.any(f[merges] == 1) or np.any(f[splits] == -1)


def test_solve_oriented_holds_caps_against_the_weights_and_raises_k():
    # a chain whose weights all say "expanding": the top cap must still close (f = +1)
    w = np.array([-0.3, -0.3, -0.3, -0.01])
    forced = S.forced_orientation(4, chain(4))
    f, mismatch, switches, used = S.solve_oriented(w, chain(4), cones=1, forced=forced)
    assert f[0] == -1 and f[-1] == 1
    assert used == 2 and switches == 1
    assert mismatch == pytest.approx(-(f @ w))  # the true weights, not the forcing ones
    # with room for the switch, K stays as asked and the answer is the unforced optimum
    f2, _, _, used2 = S.solve_oriented(w, chain(4), cones=2, forced=forced)
    assert used2 == 2 and f2.tolist() == [-1, -1, -1, 1]


def test_segment_closes_every_cap_of_a_real_mesh(meshes_dir):
    """Every top cap contracts, every bottom cap expands (else no x, y move can fix it)."""
    from springcam.pipeline import analyze

    an = analyze(meshes_dir / "suzanne.obj", cones=2, slices=30)
    seg = an.segmentation
    cap = np.zeros(len(an.layered.faces), bool)
    cap[seg.end_caps] = True
    forced = S.forced_orientation(an.layered.n_layers, an.layered.layer_pairs,
                                  an.layered.face_layer, cap, holes=S.hole_sides(an.layered))
    assert np.count_nonzero(forced) >= 2
    held = forced != 0
    assert np.all(seg.f[held] == forced[held])
    assert seg.cones_asked == 2 and seg.cones >= 2
    assert seg.switches <= seg.cones - 1


def test_the_floor_of_a_hole_contracts_and_its_ceiling_expands():
    """A cap whose slices are all hole loops looks into the hole: a floor (a cup's, a
    bowl's cavity) faces up, so it must contract, and a ceiling (a hole open downwards)
    expand; forced like an outer bottom cap, a bowl's cavity floor was carved through."""
    pairs = np.array([[0, 1], [2, 3], [4, 5]])
    # 0 → 1: a blob; 2 → 3: a void inside (floor 2 under hole loops, ceiling 3 over them);
    # 4 → 5: a bottom cap under outer loops, then a ceiling over hole loops
    below_holes = np.array([False, False, False, True, False, True])
    above_holes = np.array([False, False, True, False, False, False])
    assert S.forced_orientation(6, pairs).tolist() == [-1, 1, -1, 1, -1, 1]
    forced = S.forced_orientation(6, pairs, holes=(below_holes, above_holes))
    assert forced.tolist() == [-1, 1, 1, -1, -1, -1]


def test_hole_sides_of_a_cup():
    """An open cup upright: the cavity's floor layer has hole loops only above it."""
    import trimesh

    from springcam.geometry.layering import layer_mesh
    from springcam.geometry.shapes import _manifold, _trimesh

    cup = trimesh.creation.cylinder(radius=30, height=60, sections=48)
    cup.apply_translation((0, 0, 30))
    cavity = trimesh.creation.cylinder(radius=22, height=60, sections=48)
    cavity.apply_translation((0, 0, 40))  # floor at z = 10
    m = _trimesh(_manifold(cup) - _manifold(cavity))
    lay = layer_mesh(np.asarray(m.vertices), np.asarray(m.faces), slices=8, face_budget=3000)
    below, above = S.hole_sides(lay)
    has_below = np.bincount(lay.layer_pairs[:, 1], minlength=lay.n_layers) > 0
    floors = np.flatnonzero(above & ~has_below)
    assert len(floors) == 1
    z = lay.vertices[lay.faces[lay.face_layer == floors[0]], 2]
    assert z.min() == pytest.approx(10.0, abs=1e-6)
    assert not below[floors[0]]
    seg = S.segment(lay, cones=4)
    assert seg.f[floors[0]] == 1


def _legs_bar_tips(solid_union):
    """Two upright legs (z 0-40) joined by a bar at z 22-28 only: a slab 18-34 holds one
    connected layer with two loops below (the legs) and two above (their tips)."""
    import trimesh

    legs = [trimesh.creation.box(extents=(8, 8, 40)) for _ in range(2)]
    legs[0].apply_translation((-20, 0, 20))
    legs[1].apply_translation((20, 0, 20))
    bar = trimesh.creation.box(extents=(48, 8, 6))
    bar.apply_translation((0, 0, 25))
    return solid_union(*legs, bar)


def test_a_layer_joined_both_ways_gets_a_plane_where_it_is_one_loop(solid_union):
    """Neither orientation keeps such a layer in one piece (expanding, it is inside its two
    upper loops; contracting, inside its two lower ones): ``join_planes`` puts a plane
    through the bar, and with it every layer can be oriented and the shape stays one body."""
    from springcam.geometry.layering import layer_mesh
    from springcam.geometry.projection import project_shape

    mesh = _legs_bar_tips(solid_union)
    v, f = np.asarray(mesh.vertices, float), np.asarray(mesh.faces)
    lay = layer_mesh(v, f, heights=[6.0, 18.0, 34.0], face_budget=4000)
    bad = S.unorientable_layers(lay)
    assert len(bad) == 1 and lay.layer_slab[bad[0]] == 2
    extra = S.join_planes(lay)
    assert len(extra) == 1 and 22.0 < extra[0] < 28.0  # inside the bar
    fixed = layer_mesh(v, f, heights=np.union1d(lay.heights, extra), face_budget=4000)
    assert len(fixed.heights) == 4 and len(S.unorientable_layers(fixed)) == 0
    assert len(S.join_planes(fixed)) == 0
    seg = S.segment(fixed, cones=4)
    below, above = S.outer_loops(fixed)
    assert np.all(seg.f[(below >= 2) & (above <= 1)] == -1)  # legs into the bar: expands
    assert np.all(seg.f[(above >= 2) & (below <= 1)] == 1)  # the bar into the tips: contracts
    shape = project_shape(fixed, seg, a_min=0.2)
    assert not [x for x in shape.fallbacks if "came apart" in x]
    # without the plane the projection cannot hold both legs and tips as one body
    lost = project_shape(lay, S.segment(lay, cones=4), a_min=0.2)
    assert [x for x in lost.fallbacks if "came apart" in x]


def test_analyze_adds_the_join_plane(solid_union, tmp_path):
    from springcam.pipeline import analyze

    mesh = _legs_bar_tips(solid_union)
    mesh.export(tmp_path / "legs.stl")
    # planes at 6.7, 20 and 33.3: the slab 20-33.3 holds the bar and the legs' tips above it
    an = analyze(tmp_path / "legs.stl", axis="z", slices=3, height_mm=40.0, cones=4)
    hs = an.layered.heights
    assert len(hs) == 4 and 22.0 < hs[2] < 28.0
    assert len(S.unorientable_layers(an.layered)) == 0
