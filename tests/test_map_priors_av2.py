"""Map priors on the real Argoverse 2 samples: lane polygons, pruned solid-line lane changes, the logged
future of moving vehicles inside their reachable lanes, raster vs exact point-in-polygon, the input raster,
the SDV route."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import shapely
import torch
from av2_tracks import av2_samples, map_archives

from rl_prior.geometry import world_to_actor
from rl_prior.grid import RasterGrid, flat_pixel_index, lookup_mask
from rl_prior.maps import (
    INPUT_CHANNELS,
    LaneType,
    MarkType,
    ScenarioPriors,
    apply_traffic_rules,
    input_raster,
)
from rl_prior.maps.av2_map import load_av2_map
from rl_prior.maps.rules import EdgeKind, crossable, lane_graph_edges

pytestmark = pytest.mark.av2
MOVING = 1.0  # m/s


def _maps(root: Path):
    yield from map_archives(root)


@pytest.fixture(scope="module")
def scenes(av2_root):
    """(name, lane graph, vehicles with their logged futures) for every sample with tracks."""
    return av2_samples(av2_root)


def test_every_vehicle_lane_segment_gets_a_polygon(av2_root):
    n = 0
    for name, archive in _maps(av2_root):
        graph = load_av2_map(archive)
        index = graph.index
        for seg in graph.vehicle_segments():
            poly = index.polygons[index.position[seg.id]]
            assert poly.is_valid and poly.area > 0, (name, seg.id)
            # a lane's area is about its length times its width (2-6 m wide lanes)
            assert 1.5 * seg.length <= poly.area <= 7.0 * seg.length, (name, seg.id, poly.area, seg.length)
            n += 1
    assert n > 400


def test_lane_changes_across_solid_markings_are_pruned(av2_root):
    kept = pruned_solid = 0
    for _, archive in _maps(av2_root):
        graph = load_av2_map(archive)
        pruned = apply_traffic_rules(graph)
        for lane, out in lane_graph_edges(graph).items():
            seg = graph.segments[lane]
            after = {(e.target, e.kind) for e in pruned[lane]}
            for e in out:
                if graph.segments[e.target].lane_type is LaneType.BIKE:
                    assert (e.target, e.kind) not in after  # bike lanes are closed to vehicles
                    continue
                if e.kind is EdgeKind.SUCCESSOR:
                    assert (e.target, e.kind) in after  # no signal states in AV2: other successors stay
                    continue
                mark = seg.left_mark if e.kind is EdgeKind.LEFT else seg.right_mark
                if not crossable(mark, from_owner=True) or e.oncoming:
                    assert (e.target, e.kind) not in after, (lane, e, mark)
                    pruned_solid += "SOLID" in mark.value
                elif (e.target, e.kind) in after:
                    kept += 1
    assert pruned_solid > 50 and kept > 50  # the samples exercise both (numbers: test output below)
    print(f"lane changes: {pruned_solid} pruned across solid markings, {kept} kept")


def test_mixed_markings_in_the_samples_are_consistent_with_inside_out_semantics(av2_root):
    """Where a lane's boundary is DASH_SOLID_*, its same-direction neighbour's side is SOLID_DASH_*."""
    pairs = 0
    for _, archive in _maps(av2_root):
        graph = load_av2_map(archive)
        for lane, out in lane_graph_edges(graph).items():
            seg = graph.segments[lane]
            for e in out:
                if e.kind is not EdgeKind.RIGHT or e.oncoming:
                    continue
                mine, theirs = seg.right_mark, graph.segments[e.target].left_mark
                if "DASH_SOLID" in mine.value:
                    assert theirs is MarkType(mine.value.replace("DASH_SOLID", "SOLID_DASH")), (
                        lane,
                        mine,
                        theirs,
                    )
                    pairs += 1
    assert pairs >= 10


def test_moving_vehicles_logged_future_lies_in_their_reachable_lanes(scenes):
    n_all = in_all = n_on = in_on = n_lane = in_lane = n_out = 0
    grid = RasterGrid()
    for _, graph, vehicles in scenes:
        scene = ScenarioPriors(graph, {})
        index = graph.index
        any_lane = shapely.union_all(index.polygons)
        for v in vehicles:
            future = v.future[1:]
            ok = np.isfinite(future).all(-1)
            if v.speed < MOVING or not ok.any():
                continue
            priors = scene.actor(v.position, v.heading, v.length, v.width, v.speed)
            polys = [index.polygons[index.position[lane]] for lane in priors.reachable_lanes]
            reach = shapely.union_all(polys) if polys else shapely.Polygon()
            inside = shapely.contains_xy(reach, future[ok, 0], future[ok, 1])
            on_lane = shapely.contains_xy(any_lane, future[ok, 0], future[ok, 1])
            n_all, in_all = n_all + ok.sum(), in_all + inside.sum()
            local = world_to_actor(future[ok], np.array([*v.position, v.heading]))
            n_out += int((~flat_pixel_index(torch.from_numpy(local)[None], grid)[1]).sum())
            if priors.association.lanes:
                n_on, in_on = n_on + ok.sum(), in_on + inside.sum()
                n_lane, in_lane = n_lane + on_lane.sum(), in_lane + (inside & on_lane).sum()
    print(
        f"\nmoving vehicles' logged 5 s future inside their reachable lanes: "
        f"{in_all}/{n_all} = {in_all / n_all:.3f} "
        f"of all waypoints; {in_on}/{n_on} = {in_on / n_on:.3f} for vehicles associated to a lane; "
        f"{in_lane}/{n_lane} = {in_lane / n_lane:.3f} of those waypoints that lie on any mapped lane; "
        f"{n_out} outside the default raster extent"
    )
    assert n_out / n_all < 0.01  # the default extent covers the samples' speeds
    assert n_all > 1000
    # measured 0.71 / 0.86 / 0.98: the misses are waypoints off every mapped lane (parking, the map crop)
    # and a few rule violations (solid-line crossings), which Eq. 1 does not penalise.
    assert in_on / n_on >= 0.80
    assert in_lane / n_lane >= 0.95


def test_raster_agrees_with_exact_point_in_polygon(scenes):
    grid = RasterGrid()
    rng = np.random.default_rng(0)
    agree = total = 0
    for _, graph, vehicles in scenes:
        scene = ScenarioPriors(graph, {})
        index = graph.index
        for v in vehicles[:: max(1, len(vehicles) // 15)]:
            priors = scene.actor(v.position, v.heading, v.length, v.width, v.speed)
            if not priors.reachable_lanes:
                continue
            pose = np.array([*v.position, v.heading])
            world = shapely.union_all([index.polygons[index.position[lane]] for lane in priors.reachable_lanes])
            union = shapely.transform(world, lambda c, p=pose: world_to_actor(c, p))
            pts = rng.uniform([grid.x_min, grid.y_min], [grid.x_max, grid.y_max], size=(4000, 2))
            # away from boundaries: farther than a pixel's half-diagonal from the union's edge
            far = shapely.distance(union.boundary, shapely.points(pts)) > grid.resolution * 0.75
            pts = pts[far]
            exact = shapely.contains_xy(union, pts[:, 0], pts[:, 1])
            raster, _ = lookup_mask(
                torch.from_numpy(priors.reachable_mask)[None], torch.from_numpy(pts)[None, None], grid
            )
            agree += int((raster[0, 0].numpy() == exact).sum())
            total += len(pts)
    print(f"\nraster vs shapely point-in-polygon: {agree}/{total} = {agree / total:.5f}")
    assert total > 50_000 and agree / total >= 0.995


def test_input_raster_channels(scenes):
    grid = RasterGrid()
    _, graph, vehicles = next(s for s in scenes if s[0].startswith("adcf7d18"))
    v = next(v for v in vehicles if v.track_id.startswith("AV"))
    raster = input_raster(graph, {}, v.position, v.heading, grid)
    assert raster.shape == (len(INPUT_CHANNELS), *grid.shape) and raster.dtype == np.float32
    lanes = raster[INPUT_CHANNELS.index("drivable_lanes")] > 0
    assert 0.05 < lanes.mean() < 0.9
    cos = raster[INPUT_CHANNELS.index("lane_direction_cos")]
    sin = raster[INPUT_CHANNELS.index("lane_direction_sin")]
    norm = np.hypot(cos, sin)
    assert (np.abs(norm[lanes] - 1) < 1e-3).mean() > 0.95  # a unit direction on (almost) every lane pixel
    ahead = lanes & (np.abs(grid.pixel_centers().numpy()[..., 1]) < 1.0)  # the SDV's own lane, near y = 0
    assert np.median(cos[ahead]) > 0.9  # it drives along its lane
    for name in ("solid_boundaries", "dashed_boundaries", "crosswalks"):
        assert raster[INPUT_CHANNELS.index(name)].any(), name
    assert not raster[INPUT_CHANNELS.index("red_lanes")].any()  # AV2 has no signal states


def test_sdv_route_contains_the_sdvs_own_future(scenes):
    grid = RasterGrid()
    inside = total = 0
    for name, graph, vehicles in scenes:
        for sdv in (v for v in vehicles if v.track_id.startswith("AV")):
            future = sdv.future[1:]
            if not np.isfinite(future).all(-1).any():
                continue
            scene = ScenarioPriors(
                graph,
                {},
                sdv_position=sdv.position,
                sdv_heading=sdv.heading,
                sdv_future=future,
                sdv_length=sdv.length,
                sdv_width=sdv.width,
                sdv_speed=sdv.speed,
            )
            assert scene.route.status in ("ok", "unruled"), (name, sdv.track_id, scene.route.status)
            priors = scene.actor(sdv.position, sdv.heading, sdv.length, sdv.width, sdv.speed)
            local = world_to_actor(future[np.isfinite(future).all(-1)], np.array([*sdv.position, sdv.heading]))
            hit, _ = lookup_mask(torch.from_numpy(priors.route_mask)[None], torch.from_numpy(local)[None, None], grid)
            inside, total = inside + int(hit.sum()), total + hit.numel()
    print(f"\nSDV's own logged future inside its route mask: {inside}/{total} = {inside / total:.3f}")
    assert total >= 50 and inside / total >= 0.9
