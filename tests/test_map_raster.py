"""Actor-frame rasters and the entry points on hand-built maps: pixel-exact masks, the input channels, the
reachable and route masks of ``actor_prior_masks``."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
import torch
from hand_maps import LANE_WIDTH, four_way_intersection, lane, two_lane_road

from rl_prior.grid import RasterGrid
from rl_prior.maps import (
    INPUT_CHANNELS,
    MapPriorConfig,
    MarkType,
    ScenarioPriors,
    SignalState,
    actor_prior_masks,
    input_raster,
)
from rl_prior.maps.lane_graph import LaneGraph
from rl_prior.maps.raster import lane_mask

GRID = RasterGrid(x_min=-10.0, x_max=30.0, y_min=-10.0, y_max=10.0, resolution=0.5)  # 80 x 40 pixels


def _centres():
    return GRID.pixel_centers(dtype=torch.float64).numpy()


def test_lane_mask_is_pixel_exact_for_a_rotated_lane():
    # a lane heading 30 degrees, seen by an actor on it heading the same way: in the actor frame it is the
    # band |y| < 1.75 for x in [-5, 25] (the lane starts 5 m behind the actor and ends 25 m ahead)
    h = np.deg2rad(30.0)
    d = np.array([np.cos(h), np.sin(h)])
    origin = np.array([100.0, -40.0])
    graph = LaneGraph(segments={7: lane(7, origin - 5 * d, origin + 25 * d)})
    mask = lane_mask(graph, [7], np.array([*origin, h]), GRID)
    c = _centres()
    inside = (np.abs(c[..., 1]) < LANE_WIDTH / 2 - 0.05) & (c[..., 0] > -5 + 0.05) & (c[..., 0] < 25 - 0.05)
    # OpenCV also fills pixels the edge passes through: a centre up to half a pixel outside may be set
    m = GRID.resolution / 2 + 0.01
    outside = (np.abs(c[..., 1]) > LANE_WIDTH / 2 + m) | (c[..., 0] < -5 - m) | (c[..., 0] > 25 + m)
    assert mask[inside].all() and not mask[outside].any()
    assert lane_mask(graph, [], np.array([*origin, h]), GRID).sum() == 0


def test_input_raster_channels_on_the_signalised_intersection():
    graph, states = four_way_intersection({0: SignalState.RED, 1: SignalState.GREEN})
    # an actor on approach 0 (from the west, heading +x), 30 m before the centre
    pos = np.array([-30.0, -LANE_WIDTH / 2])
    raster = input_raster(graph, states, pos, 0.0, GRID)
    assert raster.shape == (len(INPUT_CHANNELS), *GRID.shape)
    ch = {name: raster[i] for i, name in enumerate(INPUT_CHANNELS)}
    c = _centres()
    on_approach = (np.abs(c[..., 1]) < 1.0) & (c[..., 0] > -5) & (c[..., 0] < 15)  # its own lane, ahead
    assert ch["drivable_lanes"][on_approach].all()
    np.testing.assert_allclose(ch["lane_direction_cos"][on_approach], 1.0, atol=1e-6)
    np.testing.assert_allclose(ch["lane_direction_sin"][on_approach], 0.0, atol=1e-6)
    # red: exactly approach 0's three connectors (they start 20 m ahead), not its own lane, not approach 1's
    red = ch["red_lanes"] > 0
    np.testing.assert_array_equal(red, lane_mask(graph, [2, 3, 4], np.array([*pos, 0.0]), GRID))
    assert red.any() and not red[on_approach].any()
    assert not ch["crosswalks"].any() and not ch["solid_boundaries"].any()  # none in this map
    green = input_raster(graph, {0: SignalState.GREEN}, pos, 0.0, GRID)
    assert not green[INPUT_CHANNELS.index("red_lanes")].any()


def test_boundary_channels_follow_the_markings():
    c = _centres()
    for mark, solid, dashed in (
        (MarkType.SOLID_WHITE, 1, 0),
        (MarkType.DASHED_WHITE, 0, 1),
        (MarkType.DASH_SOLID_WHITE, 1, 1),
    ):
        graph = two_lane_road(mark, mark)
        raster = input_raster(graph, {}, np.array([40.0, LANE_WIDTH / 2]), 0.0, GRID)
        divider = np.abs(c[..., 1] + LANE_WIDTH / 2) < 0.25  # the divider is at y = -1.75 in the actor frame
        assert raster[INPUT_CHANNELS.index("solid_boundaries")][divider].any() == bool(solid), mark
        assert raster[INPUT_CHANNELS.index("dashed_boundaries")][divider].any() == bool(dashed), mark


def test_actor_prior_masks_reachable_and_route():
    # dash-solid divider: lane 1 may change into lane 2, not back; the SDV drives along lane 2
    graph = two_lane_road(MarkType.DASH_SOLID_WHITE, MarkType.SOLID_DASH_WHITE)
    sdv_future = np.stack([np.linspace(25, 70, 10), np.full(10, -LANE_WIDTH / 2)], -1)
    kw = dict(sdv_position=np.array([20.0, -LANE_WIDTH / 2]), sdv_heading=0.0, sdv_future=sdv_future, sdv_speed=9.0)
    c = _centres()
    cfg = MapPriorConfig(grid=GRID)
    on_left = actor_prior_masks(graph, {}, np.array([30.0, 0.0 + LANE_WIDTH / 2]), 0.0, speed=8.0, config=cfg, **kw)
    # the actor frame is centred on lane 1: lane 1 is |y| < 1.75, lane 2 is y in (-5.25, -1.75)
    shift = LANE_WIDTH / 2
    own = np.abs(c[..., 1]) < shift - 0.1
    other = (c[..., 1] < -shift - 0.1) & (c[..., 1] > -3 * shift + 0.1)
    assert on_left.reachable_lanes == {1, 2} and on_left.route_status == "ok"
    assert on_left.reachable_mask[own].all() and on_left.reachable_mask[other].all()
    assert not on_left.route_mask[own].any() and on_left.route_mask[other].all()
    scene = ScenarioPriors(graph, {}, config=cfg, **kw)
    on_right = scene.actor(np.array([30.0, -shift]), 0.0, speed=8.0)
    assert on_right.reachable_lanes == {2}
    assert on_right.reachable_mask[own].all() and not on_right.reachable_mask[c[..., 1] > shift + 0.1].any()
    with pytest.raises(ValueError, match="no lane segments"):
        ScenarioPriors(LaneGraph(segments={}), {})


def _reference_raster(graph: LaneGraph, signal_states, position, heading, grid: RasterGrid) -> np.ndarray:
    """``input_raster`` written plainly, as before its speed-ups: every visible lane's polygon and every
    crosswalk filled one by one, every direction quad filled with its value one by one (later ones win)."""
    import cv2

    from rl_prior.maps.lane_graph import LaneType
    from rl_prior.maps.raster import _DASHED, _SHIFT, _SOLID, draw_polylines, extent_corners, fill_polygons, to_pixels
    from rl_prior.maps.rules import red_lanes

    pose = np.array([position[0], position[1], heading])
    index = graph.index
    visible = np.sort(index.tree.query(shapely.Polygon(extent_corners(pose, grid)), predicate="intersects"))
    segs = [graph.segments[index.ids[i]] for i in visible]
    drivable = [i for i, s in zip(visible, segs, strict=True) if s.lane_type in (LaneType.VEHICLE, LaneType.BUS)]
    out = np.zeros((len(INPUT_CHANNELS), *grid.shape), dtype=np.float32)
    out[0] = fill_polygons([graph.segments[index.ids[i]].polygon for i in drivable], pose, grid)
    solid, dashed = np.zeros(grid.shape, np.uint8), np.zeros(grid.shape, np.uint8)
    marks = [(m, line) for s in segs for m, line in ((s.left_mark, s.left_boundary), (s.right_mark, s.right_boundary))]
    draw_polylines([line for m, line in marks if m in _SOLID], pose, grid, solid, 1)
    draw_polylines([line for m, line in marks if m in _DASHED], pose, grid, dashed, 1)
    out[1], out[2] = solid, dashed
    if drivable:
        q = np.concatenate([np.arange(index.quad_start[i], index.quad_start[i + 1]) for i in drivable])
        quads = to_pixels(index.quads[q], pose, grid)
        c, s = np.cos(heading), np.sin(heading)
        d = index.quad_direction[q]
        values = np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], -1).tolist()
        direction = np.zeros((*grid.shape, 2), dtype=np.float32)
        for quad, value in zip(quads, values, strict=True):
            cv2.fillPoly(direction, [quad], value, lineType=cv2.LINE_8, shift=_SHIFT)
        out[3], out[4] = direction[..., 0], direction[..., 1]
    red = set(red_lanes(graph, signal_states)) & {index.ids[i] for i in visible}
    out[5] = fill_polygons([graph.segments[lane].polygon for lane in sorted(red)], pose, grid)
    out[6] = fill_polygons(graph.crosswalks, pose, grid)
    return out


@pytest.mark.slow
@pytest.mark.parametrize("byte_labels", [True, False], ids=["byte labels", "int32 labels"])
def test_input_raster_equals_the_plain_rasterisation_on_real_maps(av2_root, monkeypatch, byte_labels):
    """The input raster's speed-ups (quads grouped per lane and value, filled as labels and looked up; quads
    and crosswalks off the image skipped; views and map channels kept per pose) leave it bit for bit the plain
    rasterisation, for every vehicle of a real SUMO scenario with sidewalks and crosswalks (two prediction
    times, the second pass over kept answers) and of the AV2 forecasting samples."""
    from dataclasses import replace

    from sumo_configs import SMALL

    from rl_prior.data import find_av2_forecasting, load_av2_forecasting
    from rl_prior.data.scenario import VEHICLE_TYPES, Scenario
    from rl_prior.data.sumo import simulate

    if not byte_labels:
        monkeypatch.setattr("rl_prior.maps.raster._BYTE_LABELS", 0)
    grid = RasterGrid()
    sumo = [s for s in simulate(1, replace(SMALL, pedestrian_rate=0.05)).scenarios if isinstance(s, Scenario)]
    scenes = [(s, t) for s in sumo[:2] for t in (29, 39, 39)] + [
        (load_av2_forecasting(d), 49) for d in find_av2_forecasting(av2_root)
    ]
    checked = 0
    for s, t in scenes:
        states = s.signal_states_at(t)
        for r in np.flatnonzero(s.valid[:, t] & np.isin(s.actor_types, list(VEHICLE_TYPES))):
            position, heading = s.positions[r, t], float(s.headings[r, t])
            got = input_raster(s.lane_graph, states, position, heading, grid)
            assert np.array_equal(got, _reference_raster(s.lane_graph, states, position, heading, grid))
            checked += 1
    assert checked >= 100
    assert any(
        _reference_raster(s.lane_graph, {}, s.positions[0, 29], float(s.headings[0, 29]), grid)[6].any() for s in sumo
    )
