"""View planning: ray casting, goodness, buckets, greedy, tour, particle planner."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st
from shapely.geometry import box

from facadebot.config import CameraSection, PlanningSection
from facadebot.errors import InputError
from facadebot.planning.coverage import Coverage
from facadebot.planning.goodness import GoodnessParams, bucket_contributions, evaluate_rays
from facadebot.planning.greedy import goodness_greedy, stratified_samples
from facadebot.planning.particle import ParticleParams, ParticlePlanner
from facadebot.planning.plan import plan_scan
from facadebot.planning.raycast import cast_rays
from facadebot.planning.scene import Scene, build_scene
from facadebot.planning.tour import catmull_rom_piece, mst_order, smooth_path, two_opt
from facadebot.world.buildings import World, build_world
from facadebot.world.footprints import geojson_footprints
from facadebot.world.local_frame import LocalFrame
from facadebot.world.sample import sample_world

from .reference import reference_cast

FRAME = LocalFrame(47.0, 8.0)


def world_of(
    rings: dict[str, list[tuple[float, float]]],
    target: str,
    heights: dict[str, float] | None = None,
) -> World:
    """A world from local-metre rings (first → target selection by name)."""
    features = []
    for name, ring in rings.items():
        xy = np.asarray(ring, float)
        lon, lat = FRAME.to_wgs84(xy[:, 0], xy[:, 1])
        props: dict[str, object] = {"name": name}
        if heights and name in heights:
            props["height"] = heights[name]
        features.append(
            {
                "type": "Feature",
                "properties": props,
                "geometry": {
                    "type": "Polygon",
                    "coordinates": [np.column_stack([lon, lat]).tolist()],
                },
            }
        )
    doc = {"type": "FeatureCollection", "features": features}
    return build_world(geojson_footprints(doc, "test"), target=target, origin=(47.0, 8.0))


def long_wall_scene(height_m: float = 15.0) -> Scene:
    """One 200 m × 20 m building whose south wall (y = 0) faces open ground."""
    world = world_of(
        {"slab": [(-100, 0), (100, 0), (100, 20), (-100, 20), (-100, 0)]},
        "slab",
        {"slab": height_m},
    )
    return build_scene(world, d_max_m=50.0, clearance_m=0.5, bucket_width_m=2.0)


@pytest.fixture(scope="module")
def campus() -> World:
    return build_world(geojson_footprints(sample_world(0), "sample"), target="Hall A")


# --------------------------------------------------------------------------- ray casting


@settings(max_examples=40, deadline=None)
@given(
    walls=st.lists(st.tuples(*[st.floats(-30, 30)] * 4), min_size=1, max_size=12),
    positions=st.lists(st.tuples(st.floats(-40, 40), st.floats(-40, 40)), min_size=1, max_size=3),
)
def test_fast_caster_matches_the_shapely_reference(walls: list, positions: list) -> None:
    seg = np.array(walls, float).reshape(-1, 2, 2)
    seg = seg[np.hypot(*(seg[:, 1] - seg[:, 0]).T) > 0.1]
    if len(seg) == 0:
        return
    q = np.array(positions, float)
    n_rays = 72
    fast = cast_rays(q, seg[:, 0], seg[:, 1], n_rays, 60.0)
    ref_wall, ref_t = reference_cast(q, seg[:, 0], seg[:, 1], n_rays, 60.0)
    # Rays through (within 1e-7 m of) a wall's end point may go either way in floating point,
    # in both implementations; their rule is tested on its own below. All others must agree.
    clean = ~_grazes_an_end_point(q, seg, fast.directions)
    hit = clean & np.isfinite(ref_t)
    np.testing.assert_allclose(fast.t_m[hit], ref_t[hit], rtol=1e-9, atol=1e-9)
    # The same wall, except where two walls are hit at the same distance (overlapping walls:
    # the tie rule is "lowest index", but the two computed distances may differ by one ulp).
    same = fast.wall == ref_wall
    tie = np.isfinite(ref_t) & np.isclose(fast.t_m, ref_t, rtol=1e-9, atol=1e-9)
    assert np.all(same[clean] | tie[clean])
    assert np.array_equal(fast.wall[clean] >= 0, ref_wall[clean] >= 0)


def _grazes_an_end_point(q: np.ndarray, seg: np.ndarray, directions: np.ndarray) -> np.ndarray:
    ends = np.concatenate([seg[:, 0], seg[:, 1]])
    rel = ends[None, :, :] - q[:, None, :]  # (n, m, 2)
    cross = (
        rel[:, None, :, 0] * directions[None, :, None, 1]
        - rel[:, None, :, 1] * directions[None, :, None, 0]
    )
    ahead = (
        rel[:, None, :, 0] * directions[None, :, None, 0]
        + rel[:, None, :, 1] * directions[None, :, None, 1]
    )
    return np.asarray(np.any((np.abs(cross) < 1e-7) & (ahead > -1e-7), axis=2))


def test_a_ray_through_a_shared_vertex_hits_the_lower_wall_index() -> None:
    # Two walls meeting at (10, 0); ray 0 (east) goes exactly through the shared vertex, where
    # both give t = 10 exactly: the tie goes to the lower index, whichever wall that is.
    lower = (np.array([10.0, -5.0]), np.array([10.0, 0.0]))  # the vertex is its end (u = 1)
    upper = (np.array([10.0, 0.0]), np.array([10.0, 5.0]))  # the vertex is its start (u = 0)
    for walls, u in (((lower, upper), 1.0), ((upper, lower), 0.0)):
        starts = np.array([w[0] for w in walls])
        ends = np.array([w[1] for w in walls])
        hits = cast_rays([[0.0, 0.0]], starts, ends, 4, 50.0)
        assert hits.wall[0, 0] == 0
        assert hits.t_m[0, 0] == 10.0
        assert hits.u[0, 0] == pytest.approx(u, abs=1e-12)
        ref_wall, ref_t = reference_cast(np.zeros((1, 2)), starts, ends, 4, 50.0)
        assert (ref_wall[0, 0], ref_t[0, 0]) == (0, pytest.approx(10.0))


def test_a_ray_along_a_wall_does_not_hit_it() -> None:
    # The wall lies on the x axis ahead of the position; ray 0 runs along it.
    hits = cast_rays([[0.0, 0.0]], np.array([[5.0, 0.0]]), np.array([[15.0, 0.0]]), 4, 50.0)
    assert hits.wall[0, 0] == -1
    assert math.isinf(hits.t_m[0, 0])


def test_hits_beyond_range_and_at_the_origin_are_ignored() -> None:
    starts, ends = np.array([[60.0, -5.0], [0.0, -5.0]]), np.array([[60.0, 5.0], [0.0, 5.0]])
    hits = cast_rays([[0.0, 0.0]], starts, ends, 4, 50.0)
    assert hits.wall[0, 0] == -1  # the only wall east is 60 m away
    assert hits.wall[0, 2] == -1  # the wall through the position itself is not seen from it


# --------------------------------------------------------------------------- goodness


@pytest.mark.parametrize("d", [5.0, 20.0, 40.0])
def test_head_on_wall_terms(d: float) -> None:
    scene = long_wall_scene(height_m=15.0)
    params = GoodnessParams()
    rays = evaluate_rays(scene, [[0.0, -d]], params)
    north = 90  # ray index at yaw 90°: straight at the wall
    assert rays.hits.t_m[0, north] == pytest.approx(d)
    assert rays.foreshortening[0, north] == pytest.approx(1.0)
    h = d * math.tan(math.radians(30.0))
    assert rays.framing[0, north] == pytest.approx(min(h, 15.0) / max(h, 15.0))
    assert rays.goodness[0, north] == pytest.approx(min(h, 15.0) / max(h, 15.0))
    # The ray lands in the bucket at x = 0, and deposits Γ·ℓ/b with ℓ = d·Δφ.
    bucket = rays.bucket[0, north]
    assert scene.buckets.s0_m[bucket] <= 100.0 <= scene.buckets.s1_m[bucket]
    assert rays.deposit[0, north] == pytest.approx(
        rays.goodness[0, north] * d * math.radians(1.0) / 2.0
    )


def test_framing_peaks_where_the_top_row_meets_the_roof() -> None:
    scene = long_wall_scene(height_m=15.0)
    d_peak = 15.0 / math.tan(math.radians(30.0))
    rays = evaluate_rays(scene, [[0.0, -d_peak]], GoodnessParams())
    assert rays.framing[0, 90] == pytest.approx(1.0)


def test_incidence_limit_is_inclusive_at_exactly_tau() -> None:
    scene = long_wall_scene()
    rays = evaluate_rays(scene, [[0.0, -10.0]], GoodnessParams(fov_h_deg=60.0))
    # −r·n = sin(yaw) for the south wall: yaw 60° is exactly τ = 30° off the normal.
    assert rays.bucket[0, 60] >= 0
    assert rays.bucket[0, 120] >= 0
    assert rays.foreshortening[0, 60] == pytest.approx(math.cos(math.radians(30.0)))
    assert rays.bucket[0, 59] == -1
    assert rays.bucket[0, 121] == -1
    assert rays.hits.wall[0, 59] >= 0  # it hits the wall, but too obliquely to count


def test_range_limits() -> None:
    scene = long_wall_scene()
    near = evaluate_rays(scene, [[0.0, -0.8]], GoodnessParams(d_min_m=1.0))
    assert near.bucket[0, 90] == -1
    far = evaluate_rays(scene, [[0.0, -45.0]], GoodnessParams(d_max_m=40.0))
    assert far.bucket[0, 90] == -1


def test_occluded_and_back_walls_score_nothing() -> None:
    world = world_of(
        {
            "target": [(0, 0), (20, 0), (20, 10), (0, 10), (0, 0)],
            "kiosk": [(8, -6), (12, -6), (12, -4), (8, -4), (8, -6)],
        },
        "target",
    )
    scene = build_scene(world, d_max_m=50.0, clearance_m=0.5, bucket_width_m=2.0)
    rays = evaluate_rays(scene, [[10.0, -20.0]], GoodnessParams())
    assert rays.hits.wall[0, 90] >= 0
    assert scene.edge_wall[rays.hits.wall[0, 90]] == -1
    assert rays.goodness[0, 90] == 0.0


def test_binary_visibility_and_bad_params() -> None:
    scene = long_wall_scene()
    rays = evaluate_rays(scene, [[0.0, -10.0]], GoodnessParams(binary=True))
    assert set(np.unique(rays.goodness)) == {0.0, 1.0}
    with pytest.raises(InputError, match="d_min_m must be"):
        GoodnessParams(d_min_m=5.0, d_max_m=5.0)
    with pytest.raises(InputError, match="fov_h_deg must be in"):
        GoodnessParams(fov_h_deg=190.0)


def test_a_fully_seen_bucket_collects_its_mean_goodness() -> None:
    """The ℓ/b normalisation: near and far views of the same bucket deposit the same if equally good."""
    scene = long_wall_scene(height_m=15.0)
    binary = GoodnessParams(binary=True, n_rays=3600)
    near = bucket_contributions(evaluate_rays(scene, [[0.0, -5.0]], binary), len(scene.buckets))
    far = bucket_contributions(evaluate_rays(scene, [[0.0, -40.0]], binary), len(scene.buckets))
    centre = int(np.argmin(np.abs(scene.buckets.center[:, 0]) + np.abs(scene.buckets.center[:, 1])))
    assert near[0, centre] == pytest.approx(1.0, abs=0.1)
    assert far[0, centre] == pytest.approx(1.0, abs=0.1)


# --------------------------------------------------------------------------- buckets and greedy


def test_buckets_fill_and_saturate() -> None:
    scene = long_wall_scene()
    contributions = np.array(
        [[0.6] * len(scene.buckets), [0.3] * len(scene.buckets)], dtype=np.float32
    )
    cov = Coverage.for_candidates(scene.buckets, contributions, bucket_goodness=1.0)
    assert np.allclose(cov.threshold, 0.6)  # capped at the best single candidate
    assert cov.gain(contributions[0]).item() == pytest.approx(0.6 * len(scene.buckets))
    cov.deposit(contributions[1])
    assert cov.fraction == 0.0
    added = cov.deposit(contributions[0])
    assert added == pytest.approx(0.3 * len(scene.buckets))  # capped at the threshold
    assert cov.fraction == 1.0
    assert cov.gain(contributions).max() == 0.0


def test_bucket_layout() -> None:
    scene = long_wall_scene()
    assert sorted(round(w.length_m, 3) for w in scene.walls) == [20.0, 20.0, 200.0, 200.0]
    assert len(scene.buckets) == 100 + 10 + 100 + 10
    assert np.all(scene.buckets.width_m <= 2.0 + 1e-9)
    assert scene.buckets.p1_m[-1] == pytest.approx(440.0)


def test_greedy_never_repicks_or_picks_a_useless_guard() -> None:
    # Candidate 0 fills half of bucket 0 each time; a re-pick would look useful.
    contributions = np.array([[0.5, 0.0], [0.0, 0.2], [0.0, 0.0]], dtype=np.float32)
    scene_buckets = long_wall_scene().buckets
    cov = Coverage(
        np.array([1.0, 0.2]), np.zeros(2), np.array([2.0, 2.0]), np.array([True, True]), "test"
    )
    assert scene_buckets is not None
    result = goodness_greedy(contributions, cov, coverage_target=1.0)
    assert result.chosen == [0, 1]
    assert len(set(result.chosen)) == len(result.chosen)
    assert all(g > 0 for g in result.gains)


def test_greedy_on_the_campus_covers_99_percent(campus: World) -> None:
    plan = plan_scan(campus, PlanningSection(), CameraSection(), method="greedy", baseline=False)
    assert plan.coverage.fraction >= 0.99
    assert len({(g.x_m, g.y_m) for g in plan.guards}) == len(plan.guards)
    assert plan.tour_lengths_m["two_opt_m"] <= plan.tour_lengths_m["mst_walk_m"] + 1e-9
    assert 10.0 < plan.coverage.uncoverable_length_m < 20.0  # the wall behind the bike shed
    assert_path_is_free(plan.path, campus, PlanningSection().clearance_m)
    for g in plan.guards:
        assert g.spans
        assert all(0 <= s.wall_id < len(plan.scene.walls) for s in g.spans)
        assert g.tilt_deg == 15.0


def assert_path_is_free(path: np.ndarray, world: World, clearance_m: float) -> None:
    line = shapely.linestrings(path)
    obstacles = shapely.unary_union(list(world.blocks))
    assert not line.intersects(obstacles)
    assert line.distance(obstacles) >= clearance_m - 1e-6


def test_no_free_candidate_is_an_error(campus: World) -> None:
    scene = build_scene(campus, d_max_m=0.51, clearance_m=0.5, bucket_width_m=2.0)
    with pytest.raises(InputError, match="no free candidate position within d_max"):
        stratified_samples(scene, 5.0, np.random.default_rng(0))


# --------------------------------------------------------------------------- tour


def tree_metric() -> np.ndarray:
    """Path distances of the tree 0-1 (1), 1-2 (1), 2-3 (1), 1-4 (0.5), 2-5 (2)."""
    edges = {(0, 1): 1.0, (1, 2): 1.0, (2, 3): 1.0, (1, 4): 0.5, (2, 5): 2.0}
    from scipy.sparse.csgraph import shortest_path

    g = np.zeros((6, 6))
    for (a, b), w in edges.items():
        g[a, b] = g[b, a] = w
    return np.asarray(shortest_path(g, directed=False))


def test_mst_walk_starts_at_the_tallest_root_and_visits_short_subtrees_first() -> None:
    assert mst_order(tree_metric()) == [0, 1, 4, 2, 3, 5]


def test_two_opt_improves_a_crossing_order() -> None:
    pts = np.array([[0, 0], [1, 0], [2, 0], [3, 0]], float)
    d = np.hypot(*(pts[:, None] - pts[None]).transpose(2, 0, 1))
    assert two_opt([0, 2, 1, 3], d) == [0, 1, 2, 3]


def test_spline_falls_back_to_straight_where_it_would_leave_free_space() -> None:
    # Turning left at (10, 0), the spline swings out below y = 0 just before the corner,
    # where an obstacle sits 0.3 m under the straight path.
    obstacle = box(4, -10, 9.5, -0.3)
    free = box(-20, -20, 30, 30).difference(obstacle.buffer(0.2))
    points = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]])
    swing = catmull_rom_piece(np.vstack([2 * points[0] - points[1], points]), 8)
    assert swing[:, 1].min() < -0.5
    assert not shapely.covers(free, shapely.linestrings(swing))
    smoothed, fallbacks = smooth_path(points, free)
    assert fallbacks == 1
    assert shapely.covers(free, shapely.linestrings(smoothed))
    curved, none = smooth_path(points, box(-20, -20, 30, 30))
    assert none == 0
    assert len(curved) == 2 * 8 + 1


def test_catmull_rom_passes_through_its_control_points() -> None:
    p = np.array([[0, 0], [1, 1], [3, 1], [4, 0]], float)
    piece = catmull_rom_piece(p, 10)
    assert np.allclose(piece[0], p[1])
    assert np.allclose(piece[-1], p[2])


# --------------------------------------------------------------------------- particle planner


def particle_planner(world: World, seed: int) -> ParticlePlanner:
    planning = PlanningSection()
    params = GoodnessParams()
    scene = build_scene(world, d_max_m=50.0, clearance_m=0.5, bucket_width_m=2.0)
    samples = stratified_samples(scene, 5.0, np.random.default_rng(0))
    contributions = bucket_contributions(evaluate_rays(scene, samples, params), len(scene.buckets))
    cov = Coverage.for_candidates(scene.buckets, contributions, planning.bucket_goodness)
    return ParticlePlanner(scene, params, cov, samples, contributions, ParticleParams(), seed=seed)


def run_steps(planner: ParticlePlanner, pose: np.ndarray, n: int) -> list[tuple[float, float]]:
    out = []
    for _ in range(n):
        guard = planner.next_guard(pose)
        assert guard is not None
        planner.deposit(guard)
        pose = guard.xy
        out.append((guard.x_m, guard.y_m))
    return out


START = np.array([0.0, 60.0])


def test_particle_planner_is_deterministic_under_a_seed(campus: World) -> None:
    a = run_steps(particle_planner(campus, 7), START, 5)
    b = run_steps(particle_planner(campus, 7), START, 5)
    c = run_steps(particle_planner(campus, 8), START, 5)
    assert a == b
    assert a != c


def test_particle_planner_resumes_from_saved_state(campus: World, tmp_path: Path) -> None:
    planner = particle_planner(campus, 3)
    first = run_steps(planner, START, 3)
    saved = tmp_path / "state.json"
    saved.write_text(json.dumps(planner.save()))
    rest = run_steps(planner, np.array(first[-1]), 3)
    resumed = particle_planner(campus, 999)
    resumed.restore(json.loads(saved.read_text()))
    assert [(g.x_m, g.y_m) for g in resumed.guards] == first
    assert run_steps(resumed, np.array(first[-1]), 3) == rest


def test_restoring_onto_other_buckets_is_refused(campus: World) -> None:
    state = particle_planner(campus, 0).save()
    other = world_of({"slab": [(0, 0), (30, 0), (30, 10), (0, 10), (0, 0)]}, "slab")
    planner = particle_planner(other, 0)
    with pytest.raises(InputError, match="another bucket layout"):
        planner.restore(state)


def test_particle_plan_reaches_its_coverage_and_says_when_done(campus: World) -> None:
    plan = plan_scan(
        campus, PlanningSection(), CameraSection(), method="particle", baseline=False, start=START
    )
    assert plan.coverage.fraction >= 0.97
    assert plan.particle_steps_s
    assert plan.path[0] == pytest.approx(START)
    assert_path_is_free(plan.path, campus, PlanningSection().clearance_m)


def test_walls_facing_a_narrow_gap_are_uncoverable() -> None:
    world = world_of(
        {
            "target": [(0, 0), (30, 0), (30, 20), (0, 20), (0, 0)],
            "shed": [(-3.6, 2), (-0.6, 2), (-0.6, 18), (-3.6, 18), (-3.6, 2)],
        },
        "target",
    )
    scene = build_scene(world, d_max_m=50.0, clearance_m=0.5, bucket_width_m=2.0)
    samples = stratified_samples(scene, 5.0, np.random.default_rng(0))
    contributions = bucket_contributions(
        evaluate_rays(scene, samples, GoodnessParams()), len(scene.buckets)
    )
    cov = Coverage.for_candidates(scene.buckets, contributions, 1.0)
    west = [
        b
        for b in range(len(scene.buckets))
        if np.allclose(scene.buckets.normal[b], [-1, 0]) and 4 < scene.buckets.center[b, 1] < 16
    ]
    assert west
    assert not cov.coverable[west].any()
    assert cov.uncoverable_length_m >= 12.0
