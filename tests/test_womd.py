"""The WOMD reader: records encoded with the project's schema (signal states, the red-light rule, tracks,
errors, the download layout, skips in a cache build) and the shared real scenario."""

from __future__ import annotations

import json

import numpy as np
import pytest
import shapely
from av2_tracks import scenario_vehicles
from womd_records import CURRENT, LANES, RED_LANE, T, junction_scenario

from rl_prior import keys
from rl_prior.data.cache import build_cache
from rl_prior.data.samples import SampleConfig, build_samples, prediction_times
from rl_prior.data.scenario import SIGNAL_CODE, ActorType, DataFormatError
from rl_prior.data.sources import ScenarioSource
from rl_prior.data.splits import official_split
from rl_prior.data.womd import schema
from rl_prior.data.womd.reader import LANE_STATE_SIGNALS, find_womd, load_womd
from rl_prior.data.womd.tfrecord import write_tfrecord
from rl_prior.maps import INPUT_CHANNELS
from rl_prior.maps.lane_graph import MarkType, SignalState
from rl_prior.maps.priors import MapPriorConfig, ScenarioPriors
from rl_prior.maps.rules import TrafficRulesConfig

STOP, GO, ARROW_STOP, CAUTION, ARROW_GO = 4, 6, 1, 5, 3
MOVING = 1.0  # m/s, as the AV2 measure


def _read(tmp_path, *records, name="s.tfrecord"):
    path = write_tfrecord(tmp_path / name, records)
    return [load_womd(f"{path}#{k}") for k in range(len(records))]


def test_every_lane_state_of_every_step_is_decoded(tmp_path):
    # lane 2 cycles through all nine states; lane 5 is listed only on steps not divisible by 3
    def states(t):
        out = {RED_LANE: t % 9}
        if t % 3:
            out[5] = (5 * t) % 9
        return out

    (s,) = _read(tmp_path, junction_scenario(states))
    assert set(s.signal_states) == {2, 5} and set(s.lane_graph.signals) == {2, 5}
    unknown = SIGNAL_CODE[SignalState.UNKNOWN]
    for t in range(T):
        assert s.signal_states[2][t] == SIGNAL_CODE[LANE_STATE_SIGNALS[t % 9]], t
        expect5 = SIGNAL_CODE[LANE_STATE_SIGNALS[(5 * t) % 9]] if t % 3 else unknown
        assert s.signal_states[5][t] == expect5, t
    # the stop points are the lanes' starts: each signal governs its own lane
    assert s.lane_graph.signals[2].governed_lanes == (2,) and s.lane_graph.signals[5].governed_lanes == (5,)
    assert s.signal_states_at(4)[2] is SignalState.RED  # LANE_STATE_STOP
    assert s.signal_states_at(1)[2] is SignalState.RED  # LANE_STATE_ARROW_STOP
    assert s.signal_states_at(6)[2] is SignalState.GREEN  # LANE_STATE_GO
    assert s.signal_states_at(7)[2] is SignalState.YELLOW  # LANE_STATE_FLASHING_STOP: stop, then proceed
    assert s.signal_states_at(8)[2] is SignalState.GREEN  # LANE_STATE_FLASHING_CAUTION
    assert s.signal_states_at(0)[2] is SignalState.UNKNOWN


def test_an_unknown_signal_state_names_record_step_and_lane(tmp_path):
    path = write_tfrecord(tmp_path / "s.tfrecord", [junction_scenario(), junction_scenario(lambda t: {2: 12})])
    load_womd(f"{path}#0")
    with pytest.raises(
        DataFormatError, match=r"s\.tfrecord: record 1: step 0: lane 2: unknown traffic signal state 12"
    ):
        load_womd(f"{path}#1")


def _sdv_reachable(s, t, rules=None):
    config = MapPriorConfig(rules=rules or TrafficRulesConfig())
    scene = ScenarioPriors(s.lane_graph, s.signal_states_at(t), config=config)
    speed = float(np.linalg.norm(s.velocities[s.sdv_index, t]))
    return scene.actor(s.positions[s.sdv_index, t], s.headings[s.sdv_index, t], 4.8, 2.0, speed).reachable_lanes


def test_a_red_signal_prunes_the_lanes_past_its_stop_point(tmp_path):
    # lane 2: red (STOP) until step 19, ARROW_STOP 20..29, CAUTION 30..39, GO from 40; lane 5: ARROW_GO
    def states(t):
        lane2 = STOP if t < 20 else ARROW_STOP if t < 30 else CAUTION if t < 40 else GO
        return {RED_LANE: lane2, 5: ARROW_GO}

    (s,) = _read(tmp_path, junction_scenario(states))
    # the SDC drives lane 1 at 8 m/s, 32 m before the stop line at step 10, 8 m at step 40: its 5 s bound
    # (65 m) reaches past the junction
    for t in (CURRENT, 20):
        assert _sdv_reachable(s, t) == {1, 11, 5, 6}, t  # through-lane 2 and lane 3 behind it pruned
    assert _sdv_reachable(s, 30) == {1, 11, 2, 3, 5, 6}  # caution does not forbid entering by default ...
    assert _sdv_reachable(s, 30, TrafficRulesConfig(yellow_is_red=True)) == {1, 11, 5, 6}  # ... unless configured
    assert _sdv_reachable(s, 40) == {1, 11, 2, 3, 5, 6}


def test_a_stop_point_at_the_end_of_a_lane_governs_its_exit_lanes(tmp_path):
    (s,) = _read(tmp_path, junction_scenario(lambda t: {1: STOP}, stop_points={1: (-0.2, 0.0)}))
    assert s.lane_graph.signals[1].governed_lanes == (2, 5)
    assert _sdv_reachable(s, CURRENT) == {1, 11}


def test_the_input_raster_draws_the_red_lane_at_the_prediction_time(tmp_path):
    (s,) = _read(tmp_path, junction_scenario(lambda t: {RED_LANE: STOP if t < 30 else GO}))
    td, counts = build_samples(s, SampleConfig())
    assert prediction_times(s, SampleConfig()) == [10, 20, 30, 40]
    assert counts.samples == 8  # the two vehicles at four prediction times; the pedestrian is no sample
    red = INPUT_CHANNELS.index("red_lanes")
    raster = td.get(keys.RASTER).float()
    for i, t in enumerate(td.get(keys.TIME_INDEX).tolist()):
        lit = int((raster[i, red] > 0).sum())
        assert (lit > 50) if t < 30 else (lit == 0), (t, lit)


def test_tracks_map_and_labels(tmp_path):
    (s,) = _read(tmp_path, junction_scenario())
    assert s.source == "womd" and s.scenario_id == "junction" and s.dt == pytest.approx(0.1)
    assert s.num_steps == T and s.observed_steps == CURRENT + 1 and s.has_future
    assert s.track_ids == ["0", "7", "9"] and s.sdv_index == 0
    assert s.actor_types.tolist() == [ActorType.VEHICLE, ActorType.VEHICLE, ActorType.PEDESTRIAN]
    np.testing.assert_allclose(s.positions[1, 20], [-50.0 + 10.0 * 2.0, -3.6])
    np.testing.assert_allclose(s.velocities[0, 5], [8.0, 0.0])
    np.testing.assert_allclose(s.box_sizes[0], [4.8, 2.0], rtol=1e-6)
    assert s.track_labels["tracks_to_predict"].tolist() == [False, True, False]
    assert s.track_labels["objects_of_interest"].tolist() == [False, True, False]
    g = s.lane_graph
    assert set(g.segments) == set(LANES)
    one = g.segments[1]
    assert one.successors == (2, 5) and g.segments[2].predecessors == (1, 11)
    assert one.right_neighbor == 11 and g.segments[11].left_neighbor == 1 and one.left_neighbor is None
    assert one.left_mark is MarkType.SOLID_WHITE and one.right_mark is MarkType.DASHED_WHITE
    # half widths: 1.8 m to the road line on the left, half the 3.6 m lane spacing on the right
    np.testing.assert_allclose(one.left_boundary[:, 1], 1.8, atol=1e-9)
    np.testing.assert_allclose(one.right_boundary[:, 1], -1.8, atol=1e-9)
    assert len(g.crosswalks) == 1 and len(g.stop_signs) == 1 and g.stop_signs[0].lanes == (6,)
    assert g.segments[3].is_intersection and not one.is_intersection  # no boundaries: an intersection lane


def _bad_track(mutate):
    msg = schema.Scenario()
    msg.ParseFromString(junction_scenario())
    mutate(msg)
    return msg.SerializeToString()


def test_bad_tracks_name_file_record_and_track(tmp_path):
    def unset_type(m):
        m.tracks[1].object_type = schema.TRACK_TYPE_UNSET

    def short(m):
        del m.tracks[2].states[-1]

    def jump(m):
        m.tracks[1].states[33].center_x += 300.0

    path = write_tfrecord(tmp_path / "t.tfrecord", [_bad_track(unset_type), _bad_track(short), _bad_track(jump)])
    with pytest.raises(DataFormatError, match=r"t\.tfrecord: record 0: track 7: object type 0"):
        load_womd(f"{path}#0")
    with pytest.raises(DataFormatError, match=r"record 1: track 9: 90 states for 91 timestamps"):
        load_womd(f"{path}#1")
    with pytest.raises(DataFormatError, match=r"record 2: track '7' step 3[23]: position step disagrees"):
        load_womd(f"{path}#2")


def test_a_download_layout_lists_only_the_asked_splits(tmp_path):
    for folder, n in (("training", 2), ("validation", 1), ("testing", 1)):
        (tmp_path / folder).mkdir()
        records = [junction_scenario(scenario_id=f"{folder}{k}") for k in range(n)]
        write_tfrecord(tmp_path / folder / f"{folder}.tfrecord-00000-of-00001", records)
    items = find_womd(tmp_path, ("train", "val"))
    assert [official_split(i) for i in items] == ["train", "train", "val"]
    assert [i.rsplit("#", 1)[1] for i in items] == ["0", "1", "0"]
    source = ScenarioSource("womd", root=str(tmp_path), splits=("val",))
    (item,) = source.items()
    s = source.load(item)
    assert s.split == "val" and s.scenario_id == "validation0"
    assert source.describe()["items"] == ["validation/validation.tfrecord-00000-of-00001#0"]
    with pytest.raises(DataFormatError, match=r"no WOMD folder of the splits \['val'\] \(found \['training'\]\)"):
        find_womd(_only_training(tmp_path), ("val",))
    (tmp_path / "empty").mkdir()
    with pytest.raises(DataFormatError, match="empty: no TFRecord files"):
        find_womd(tmp_path / "empty")


def _only_training(tmp_path):
    root = tmp_path / "only"
    (root / "training").mkdir(parents=True)
    write_tfrecord(root / "training" / "x.tfrecord-00000-of-00001", [junction_scenario()])
    return root


def test_a_cache_build_counts_and_reports_corrupt_records(tmp_path):
    root = tmp_path / "womd"
    root.mkdir()
    write_tfrecord(
        root / "a.tfrecord", [junction_scenario(scenario_id="good0"), junction_scenario(scenario_id="good1")]
    )
    bad = write_tfrecord(root / "b.tfrecord", [junction_scenario(scenario_id="flipped"), b"\xff\xff\xff\xff"])
    raw = bytearray(bad.read_bytes())
    raw[5000] ^= 0x10  # inside record 0's data
    bad.write_bytes(bytes(raw))
    (root / "c.tfrecord").write_text("not a TFRecord\n")
    cut = write_tfrecord(root / "d.tfrecord", [junction_scenario(scenario_id="cut")])
    cut.write_bytes(cut.read_bytes()[:-100])
    info = build_cache(ScenarioSource("womd", root=str(root)), cache_root=tmp_path / "cache", progress=False)
    manifest = json.loads((info.path / "manifest.json").read_text())
    failures = {f["item"].rsplit("/", 1)[1]: f["error"] for f in manifest["failures"]}
    assert set(failures) == {"b.tfrecord#0", "b.tfrecord#1", "c.tfrecord#0", "d.tfrecord#0"}
    assert "data CRC mismatch" in failures["b.tfrecord#0"]
    assert "not a WOMD Scenario message" in failures["b.tfrecord#1"]
    assert "not a TFRecord file" in failures["c.tfrecord#0"]
    assert "truncated" in failures["d.tfrecord#0"]
    assert info.num_samples == 16 and [i for i in manifest["scenario_ids"] if i] == ["good0", "good1"]


# ---- the shared real scenario ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def shared(womd_file):
    return load_womd(f"{womd_file}#0", return_counts=True)


@pytest.mark.womd
def test_the_shared_scenario_reads(shared):
    s, counts = shared
    g = s.lane_graph
    assert s.scenario_id == "ee519cf571686d19" and s.num_tracks == 257 and s.num_steps == 91
    assert s.observed_steps == 11 and s.sdv_index == 256
    assert (s.actor_types == ActorType.VEHICLE).sum() == 189 and (s.actor_types == ActorType.PEDESTRIAN).sum() == 68
    assert s.track_labels["tracks_to_predict"].sum() == 4 and s.track_labels["objects_of_interest"].sum() == 2
    assert len(g.segments) == 114 and sum(1 for seg in g.segments.values() if seg.successors) == 104
    assert len(g.crosswalks) == 4 and len(g.stop_signs) == 4 and len(g.road_edges) == 75
    assert s.signal_states == {} and not g.signals  # the sample has no signalised lane in view
    assert counts.degenerate_lanes == counts.dropped_references == 0
    assert np.all(np.abs(s.headings) <= np.pi)
    assert 4.0 < s.box_sizes[s.sdv_index, 0] < 6.0 and 1.8 < s.box_sizes[s.sdv_index, 1] < 2.5
    widths = [np.linalg.norm(seg.left_boundary - seg.right_boundary, axis=-1).mean() for seg in g.segments.values()]
    assert 3.0 < np.median(widths) < 4.5  # US lanes are 3-4 m wide
    assert any(seg.left_mark is MarkType.DOUBLE_SOLID_YELLOW for seg in g.segments.values())


@pytest.mark.womd
def test_the_shared_scenarios_moving_vehicles_stay_in_their_reachable_lanes(shared):
    """The prior for every moving vehicle at every prediction time, and the share of logged 5 s futures
    inside the reachable lanes (the AV2 measure of tests/test_map_priors_av2.py)."""
    s, _ = shared
    index = s.lane_graph.index
    times = prediction_times(s, SampleConfig())
    assert times == [10, 20, 30, 40]
    inside = total = vehicles = 0
    for t in times:
        scene = ScenarioPriors(s.lane_graph, s.signal_states_at(t))
        for v in scenario_vehicles(s, (t,), tag_steps=False):
            future = v.future[1:]
            ok = np.isfinite(future).all(-1)
            if v.speed < MOVING or not ok.any():
                continue
            priors = scene.actor(v.position, v.heading, v.length, v.width, v.speed)
            polys = [index.polygons[index.position[lane]] for lane in priors.reachable_lanes]
            reach = shapely.union_all(polys) if polys else shapely.Polygon()
            inside += int(shapely.contains_xy(reach, future[ok, 0], future[ok, 1]).sum())
            total += int(ok.sum())
            vehicles += 1
    print(f"\nWOMD shared scenario: moving vehicles' logged 5 s future inside their reachable lanes {inside}/{total}")
    assert vehicles >= 16 and total >= 150
    assert inside / total >= 0.9


def test_the_forecast_figure_shows_the_lanes_a_red_light_closes(tmp_path):
    import matplotlib.image

    from rl_prior.metrics.figure import WOMD_CREDIT, data_credit, plot_batch_actor

    (s,) = _read(tmp_path, junction_scenario(lambda t: {RED_LANE: STOP if t < 30 else GO}))
    td, _ = build_samples(s, SampleConfig())
    grid = SampleConfig().grid
    shaded = {}
    for t in (10, 40):
        i = int(((td.get(keys.TIME_INDEX) == t) & (td.get(keys.TRACK_INDEX) == 0)).nonzero()[0, 0])
        samples = td.get(keys.FUTURE)[i][None, None].expand(1, len(td), -1, -1)  # the logged future as a sample
        path = plot_batch_actor(td, samples, i, grid, tmp_path / f"t{t}.png", credit=data_credit("womd"))
        rgb = matplotlib.image.imread(path)[..., :3]
        # the translucent red over white or grey: red well above green, green equal to blue
        overlay = (rgb[..., 0] - rgb[..., 1] > 0.3) & (rgb[..., 0] - rgb[..., 1] < 0.45)
        shaded[t] = int((overlay & (np.abs(rgb[..., 1] - rgb[..., 2]) < 0.03)).sum())
    # (measured 3676 and 238: the anti-aliased edges of the drawn trajectory match the colour test too)
    assert shaded[10] > 2000 and shaded[40] < 0.1 * shaded[10], shaded
    assert data_credit("womd") == WOMD_CREDIT and data_credit("sumo") is None


def test_the_training_config_reads_a_womd_download_by_split(tmp_path, tiny_config):
    from rl_prior.training.data import build_data

    root = tmp_path / "scenario"
    for folder, n in (("training", 2), ("validation", 1), ("testing", 1)):
        (root / folder).mkdir(parents=True)
        records = [junction_scenario(scenario_id=f"{folder}{k}") for k in range(n)]
        write_tfrecord(root / folder / f"{folder}.tfrecord-00000-of-00001", records)
    cfg = tiny_config(
        "data.source=womd", f"data.root={root}", "data.splits=[train,val]", f"data.cache_root={tmp_path / 'c'}"
    )
    data = build_data(cfg, progress=False)
    scenario = data.samples.get(keys.SCENARIO_INDEX)
    items = json.loads((data.samples.path / "manifest.json").read_text())["items"]
    assert len(items) == 3  # testing/ is not read
    assert len(data.train_index) == 16 and len(data.val_index) == 8
    assert {official_split(items[int(i)]) for i in scenario[data.train_index]} == {"train"}
    assert {official_split(items[int(i)]) for i in scenario[data.val_index]} == {"val"}


@pytest.mark.womd
def test_a_red_signal_on_the_shared_scenarios_own_map(womd_file, tmp_path):
    """The shared record with signal states added (a red light on a lane ahead of each moving vehicle in turn):
    the lanes past the stop point leave the vehicle's reachable set, the rest stays."""
    from rl_prior.data.womd.tfrecord import read_record

    raw = read_record(womd_file, 0)
    s = load_womd(f"{womd_file}#0")
    t = CURRENT
    scene = ScenarioPriors(s.lane_graph, {})
    checked = 0
    for v in scenario_vehicles(s, (t,), tag_steps=False):
        if v.speed < MOVING:
            continue
        before = scene.actor(v.position, v.heading, v.length, v.width, v.speed)
        own = set(before.association.lanes)
        successors = {e for lane in own for e in s.lane_graph.segments[lane].successors}
        ahead = sorted((successors & before.reachable_lanes) - own)  # entered ahead, not already on it
        if not ahead:
            continue
        lane = ahead[0]
        msg = schema.Scenario()
        msg.ParseFromString(raw)
        start = s.lane_graph.segments[lane].centerline[0]
        for dyn in msg.dynamic_map_states:
            ls = dyn.lane_states.add()
            ls.lane, ls.state = lane, STOP
            ls.stop_point.x, ls.stop_point.y = float(start[0]), float(start[1])
        (red,) = _read(tmp_path, msg.SerializeToString(), name=f"red{lane}.tfrecord")
        assert red.lane_graph.signals[lane].governed_lanes == (lane,)
        after = ScenarioPriors(red.lane_graph, red.signal_states_at(t)).actor(
            v.position, v.heading, v.length, v.width, v.speed
        )
        assert lane not in after.reachable_lanes and after.reachable_lanes < before.reachable_lanes
        assert set(before.association.lanes) <= after.reachable_lanes  # the vehicle keeps its own lanes
        checked += 1
    print(f"\nred light on a lane ahead: pruned for {checked} moving vehicles of the shared scenario")
    assert checked >= 3
