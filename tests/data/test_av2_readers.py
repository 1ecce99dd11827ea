"""The Argoverse 2 readers on the real sample files (expected counts, frames, the test split, bad files)."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import shapely

from rl_prior.data import DataFormatError, ScenarioSource, load_all, load_av2_forecasting, load_av2_sensor_log
from rl_prior.data.av2_forecasting import find_av2_forecasting, read_tracks
from rl_prior.data.av2_sensor import _finite_difference_velocity, find_av2_sensor_logs, quaternion_to_rotation, yaw_of
from rl_prior.data.scenario import VEHICLE_TYPES
from rl_prior.maps.av2_map import MapFormatError

pytestmark = pytest.mark.av2

VAL = "0a1e6f0a-1817-4a98-b02e-db8c9327d151"
TRAIN = "0a0a2bb7-c4f4-44cd-958a-9ee15cb34aca"
TEST = "0a0af725-fbc3-41de-b969-3be718f694e2"


def _forecasting(av2_root: Path, sid: str) -> Path:
    return av2_root / "forecasting" / sid


@pytest.mark.parametrize(
    ("sid", "tracks", "lanes", "city"),
    [(VAL, 58, 71, "austin"), (TRAIN, 40, 53, "pittsburgh"), (TEST, 19, 134, "austin")],
)
def test_forecasting_counts(av2_root, sid, tracks, lanes, city):
    s = load_av2_forecasting(_forecasting(av2_root, sid))
    rows = pd.read_parquet(_forecasting(av2_root, sid) / f"scenario_{sid}.parquet")
    assert (s.num_tracks, s.num_steps, len(s.lane_graph.segments), s.city) == (tracks, 110, lanes, city)
    assert s.valid.sum() == len(rows)  # one valid step per row
    assert s.track_ids[s.sdv_index] == "AV"
    assert s.track_ids[s.focal_index] == rows["focal_track_id"].iloc[0]
    # every row lands where it belongs
    r = rows.sample(50, random_state=0)
    idx = [s.track_ids.index(t) for t in r["track_id"]]
    np.testing.assert_array_equal(s.positions[idx, r["timestep"]], r[["position_x", "position_y"]].to_numpy())
    np.testing.assert_array_equal(s.headings[idx, r["timestep"]], r["heading"].to_numpy())


def test_forecasting_test_split_is_past_only(av2_root):
    s = load_av2_forecasting(_forecasting(av2_root, TEST))
    assert s.split == "test" and not s.has_future
    assert s.valid[:, :50].any() and not s.valid[:, 50:].any()
    full = load_av2_forecasting(_forecasting(av2_root, VAL))
    assert full.has_future and full.split == ""


def test_full_dataset_layout(av2_root, tmp_path):
    """``root/train|val|test/<id>/``: found per split, the split taken from the folder."""
    for split, sid in (("train", TRAIN), ("val", VAL), ("test", TEST)):
        (tmp_path / split).mkdir()
        (tmp_path / split / sid).symlink_to(_forecasting(av2_root, sid), target_is_directory=True)
    found = find_av2_forecasting(tmp_path)
    assert [p.parent.name for p in found] == ["test", "train", "val"]
    assert [load_av2_forecasting(p).split for p in found] == ["test", "train", "val"]
    assert [p.name for p in find_av2_forecasting(tmp_path, ("train",))] == [TRAIN]


def _copy_scenarios(av2_root: Path, dest: Path) -> Path:
    root = dest / "forecasting"
    for sid in (VAL, TRAIN, TEST):
        shutil.copytree(_forecasting(av2_root, sid), root / sid)
    return root


def test_truncated_parquet_names_the_file_and_scan_skips_it(av2_root, tmp_path):
    root = _copy_scenarios(av2_root, tmp_path)
    bad = root / TRAIN / f"scenario_{TRAIN}.parquet"
    bad.write_bytes(bad.read_bytes()[: bad.stat().st_size // 2])
    with pytest.raises(DataFormatError, match=f"{bad}.*truncated"):
        load_av2_forecasting(root / TRAIN)
    scenarios, failures = load_all(ScenarioSource("av2_forecasting", root=str(tmp_path)))
    assert sorted(s.scenario_id for s in scenarios) == sorted([VAL, TEST])
    assert len(failures) == 1 and str(bad) in failures[0].error


def test_missing_and_inconsistent_files(av2_root, tmp_path):
    root = _copy_scenarios(av2_root, tmp_path)
    archive = root / VAL / f"log_map_archive_{VAL}.json"
    archive.write_text(archive.read_text()[:1000])
    with pytest.raises(MapFormatError, match=str(archive)):
        load_av2_forecasting(root / VAL)
    archive.unlink()
    with pytest.raises(DataFormatError, match=f"{archive}: map archive not found"):
        load_av2_forecasting(root / VAL)
    tracks = root / TRAIN / f"scenario_{TRAIN}.parquet"
    df = pd.read_parquet(tracks)
    pd.concat([df, df.iloc[:1]]).to_parquet(tracks)
    with pytest.raises(DataFormatError, match="two rows for the same timestep"):
        load_av2_forecasting(root / TRAIN)
    df.drop(columns=["heading"]).to_parquet(tracks)
    with pytest.raises(DataFormatError, match=r"missing columns \['heading'\]"):
        load_av2_forecasting(root / TRAIN)


def test_quaternion_yaw_closed_form():
    theta = np.array([-3.0, -1.0, 0.0, 0.5, 2.5])
    q = np.stack([np.cos(theta / 2), 0 * theta, 0 * theta, np.sin(theta / 2)], -1)
    np.testing.assert_allclose(yaw_of(quaternion_to_rotation(q)), theta, atol=1e-12)


@pytest.fixture(scope="module")
def sensor_logs(av2_root):
    return [load_av2_sensor_log(p) for p in find_av2_sensor_logs(av2_root)]


def test_sensor_logs_counts(sensor_logs):
    assert [(s.city, s.num_steps, s.dt) for s in sensor_logs] == [("MIA", 157, 0.1), ("PIT", 156, 0.1)]
    for s in sensor_logs:
        assert s.track_ids[s.sdv_index] == "ego" and s.valid[s.sdv_index].all()


def _moving_vehicle_points(s):
    vehicle = np.isin(s.actor_types, [int(t) for t in VEHICLE_TYPES])
    moving = np.linalg.norm(s.velocities, axis=-1) > 1.0
    return s.positions[s.valid & vehicle[:, None] & moving]


def test_sensor_tracks_land_on_the_map(sensor_logs):
    """Moving vehicles composed into the city frame lie on the drivable area (>= 95 %, measured 98 % /
    96 %) and inside lane polygons (>= 65 %, measured 70 % / 85 %); left in the ego frame almost none do."""
    for s in sensor_logs:
        pts = _moving_vehicle_points(s)
        assert len(pts) > 1000
        drivable = shapely.unary_union([shapely.Polygon(p) for p in s.lane_graph.drivable_areas])
        lanes = shapely.unary_union([shapely.Polygon(seg.polygon) for seg in s.lane_graph.vehicle_segments()])
        assert shapely.contains_xy(drivable, pts[:, 0], pts[:, 1]).mean() >= 0.95
        assert shapely.contains_xy(lanes, pts[:, 0], pts[:, 1]).mean() >= 0.65
        # the raw cuboid centres (ego frame, no pose composition) do not: the transform puts them there
        raw = pd.read_feather(next(Path(s.path).glob("annotations*.feather")))[["tx_m", "ty_m"]].to_numpy()
        assert shapely.contains_xy(drivable, raw[:, 0], raw[:, 1]).mean() < 0.05


def test_sensor_velocities_are_causal(sensor_logs):
    """A logged step's velocity is its backward difference (the forward one only at a track's first step or
    the first after a gap): moving every later position leaves it as it was, on closed-form tracks and on the
    real logs."""
    p = np.array([[[0, 0], [1, 0], [3, 0], [6, 0], [0, 0], [10, 0], [12, 0]]], float)
    valid = np.array([[1, 1, 1, 1, 0, 1, 1]], bool)
    np.testing.assert_array_equal(_finite_difference_velocity(p, valid, 1.0)[0, :, 0], [1, 1, 2, 3, 0, 2, 2])
    for s in sensor_logs:
        v = _finite_difference_velocity(s.positions, s.valid, s.dt)
        np.testing.assert_array_equal(v, s.velocities)
        t = s.num_steps // 2
        later = s.positions.copy()
        later[:, t + 1 :] += 7.0
        has_past = s.valid[:, t] & s.valid[:, t - 1]
        assert has_past.sum() > 10
        np.testing.assert_array_equal(_finite_difference_velocity(later, s.valid, s.dt)[has_past, t], v[has_past, t])


def test_sensor_headings_match_motion(sensor_logs):
    """City-frame yaw (ego rotation composed with the cuboid's) points along the finite-difference motion."""
    for s in sensor_logs:
        speed = np.linalg.norm(s.velocities, axis=-1)
        moving = s.valid & (speed > 3.0)
        direction = np.arctan2(s.velocities[..., 1], s.velocities[..., 0])
        err = np.abs((direction - s.headings + np.pi) % (2 * np.pi) - np.pi)[moving]
        assert np.median(err) < 0.1


def test_sensor_bad_files(av2_root, tmp_path):
    log = find_av2_sensor_logs(av2_root)[1]
    copy = tmp_path / log.name
    shutil.copytree(log, copy)
    poses = copy / "city_SE3_egovehicle.feather"
    df = pd.read_feather(poses)
    ann = pd.read_feather(copy / "annotations.feather")
    df[df.timestamp_ns != ann.timestamp_ns.iloc[-1]].reset_index(drop=True).to_feather(poses)
    with pytest.raises(DataFormatError, match=f"{poses}: no ego pose for 1 annotation timestamps"):
        load_av2_sensor_log(copy)
    poses.write_bytes(b"not a feather file")
    with pytest.raises(DataFormatError, match=f"{poses}: unreadable or truncated"):
        load_av2_sensor_log(copy)


# --- corruption a checksum-less file lets through (issue rows 3, 4, 13) ------------------------------------


def test_zeroed_parquet_bytes_raise_or_stay_within_half_a_metre(av2_root, tmp_path):
    """Issue 20 row 1: 64 zeroed bytes anywhere in the parquet (every 997th offset; the whole file in
    ``benchmarks/corruption_sweep.py``): the reader raises naming the file, or every position, logged velocity
    and heading is within 0.5 m, 0.5 m/s and 0.5 rad of the intact file's (on main: 4.55 m, 15.1 m/s, 1.41 rad)."""
    src = _forecasting(av2_root, TRAIN)
    parquet = tmp_path / f"scenario_{TRAIN}.parquet"
    intact, ref = (src / parquet.name).read_bytes(), read_tracks(src / parquet.name)
    raised = 0
    for offset in range(0, len(intact) - 64, 997):
        parquet.write_bytes(intact[:offset] + bytes(64) + intact[offset + 64 :])
        try:
            got = read_tracks(parquet)
        except DataFormatError as err:
            assert str(parquet) in str(err)
            raised += 1
            continue
        assert got.track_ids == ref.track_ids and (got.valid == ref.valid).all(), offset
        m = ref.valid
        assert np.abs(got.positions - ref.positions)[m].max() <= 0.5, offset
        assert np.abs(got.velocities - ref.velocities)[m].max() <= 0.5, offset
        assert np.abs((got.headings - ref.headings + np.pi) % (2 * np.pi) - np.pi)[m].max() <= 0.5, offset
    assert raised >= 85  # measured 94 of 98 (main: 59)


def test_position_off_by_a_kilometre_names_file_track_and_step(av2_root, tmp_path):
    root = _copy_scenarios(av2_root, tmp_path)
    tracks = root / VAL / f"scenario_{VAL}.parquet"
    df = pd.read_parquet(tracks)
    row = df.index[(df.track_id == "AV") & (df.timestep == 30)][0]
    df.loc[row, "position_x"] += 1410.0
    df.to_parquet(tracks)
    with pytest.raises(DataFormatError, match=rf"{tracks}: track 'AV' step 29: position step disagrees"):
        load_av2_forecasting(root / VAL)


def test_non_unit_quaternion_is_rejected_not_rescaled(av2_root, tmp_path):
    from rl_prior.data.validation import QUATERNION_NORM_TOLERANCE

    log = find_av2_sensor_logs(av2_root)[1]
    copy = tmp_path / log.name
    shutil.copytree(log, copy)
    ann_path = copy / "annotations.feather"
    ann = pd.read_feather(ann_path)
    row = int(np.argmax(np.abs(ann.qz.to_numpy())))  # zeroing its largest component changes the yaw most
    uuid, stamp = ann.track_uuid[row], ann.timestamp_ns[row]
    ann.loc[row, "qw"] *= 1 + 0.5 * QUATERNION_NORM_TOLERANCE  # within tolerance: accepted
    ann.to_feather(ann_path)
    load_av2_sensor_log(copy)
    ann.loc[row, "qz"] = 0.0
    ann.to_feather(ann_path)
    with pytest.raises(DataFormatError, match=rf"{ann_path}: track '{uuid}' timestamp {stamp}: quaternion norm"):
        load_av2_sensor_log(copy)


def test_missing_files_and_extra_levels_are_counted_with_the_expected_layout(av2_root, tmp_path):
    root = _copy_scenarios(av2_root, tmp_path)
    (root / TRAIN / f"scenario_{TRAIN}.parquet").unlink()
    scenarios, failures = load_all(ScenarioSource("av2_forecasting", root=str(tmp_path)))
    assert len(scenarios) == 2 and len(failures) == 1
    assert TRAIN in failures[0].error and "tracks file not found; expected layout" in failures[0].error

    nested = tmp_path / "nested"
    shutil.copytree(_forecasting(av2_root, VAL), nested / "extra" / VAL)
    scenarios, failures = load_all(ScenarioSource("av2_forecasting", root=str(nested)))
    assert scenarios == [] and len(failures) == 1 and "an extra folder level?" in failures[0].error
    with pytest.raises(DataFormatError, match=f"{tmp_path / 'empty'}: no scenario folders; expected layout"):
        (tmp_path / "empty").mkdir()
        find_av2_forecasting(tmp_path / "empty")

    logs = tmp_path / "sensor"
    for log in find_av2_sensor_logs(av2_root):
        shutil.copytree(log, logs / log.name)
    (logs / log.name / "annotations.feather").unlink()
    scenarios, failures = load_all(ScenarioSource("av2_sensor", root=str(logs)))
    assert len(scenarios) == 1 and len(failures) == 1 and "expected layout" in failures[0].error


def test_unknown_or_absent_splits_are_named(av2_root, tmp_path):
    (tmp_path / "train").mkdir()
    (tmp_path / "train" / TRAIN).symlink_to(_forecasting(av2_root, TRAIN), target_is_directory=True)
    with pytest.raises(DataFormatError, match=r"unknown AV2 split\(s\) \['validation'\]"):
        find_av2_forecasting(tmp_path, ("validation",))
    with pytest.raises(DataFormatError, match=r"none of the splits \['val'\] present \(found \['train'\]\)"):
        find_av2_forecasting(tmp_path, ("val",))


# --- issue 20: what the old checks let through ------------------------------------------------------------


def _moving_vehicle(df: pd.DataFrame) -> str:
    """The track id of a vehicle that moves at more than 5 m/s at every step (a clear direction of motion)."""
    speed = np.hypot(df.velocity_x, df.velocity_y)
    slowest = speed.groupby(df.track_id).min()
    vehicles = set(df.track_id[df.object_type == "vehicle"])
    return next(t for t in slowest.index[slowest > 5.0] if t in vehicles)


def test_constant_heading_offset_and_small_velocity_errors_name_track_and_step(av2_root, tmp_path):
    """Row 1: a track's headings all off by 1.41 rad passed the per-step heading check; a velocity off by
    4 m/s at one step, or a component of 1-2 m/s zeroed over 8 steps, passed the 5 m position-step check."""
    root = _copy_scenarios(av2_root, tmp_path)
    tracks = root / TRAIN / f"scenario_{TRAIN}.parquet"
    df = pd.read_parquet(tracks)
    tid = _moving_vehicle(df)
    rows = df.index[df.track_id == tid]
    first = int(df.timestep[rows].min())

    bad = df.copy()
    bad.loc[rows, "heading"] = (bad.heading[rows] + 1.41 + np.pi) % (2 * np.pi) - np.pi
    bad.to_parquet(tracks)
    with pytest.raises(DataFormatError, match=rf"{tracks}: track '{tid}' step {first}: heading of a moving vehicle"):
        load_av2_forecasting(root / TRAIN)

    bad = df.copy()
    bad.loc[rows[10], "velocity_x"] += 4.0  # 40 m/s^2 in and out of that step: above the vehicles' 30
    bad.to_parquet(tracks)
    step = int(df.timestep[rows[10]]) - 1
    with pytest.raises(DataFormatError, match=rf"track '{tid}' step {step}: logged velocity changes faster than 30"):
        load_av2_forecasting(root / TRAIN)

    # a pedestrian walking 1-2 m/s along x: its x velocity zeroed (what zeroed bytes of a page decode to) is
    # within the physical bounds, but a logged velocity is never exactly on an axis
    vx = df.velocity_x.abs().groupby(df.track_id).median()
    walker = next(
        t for t in vx.index[(vx > 1.0) & (vx < 2.0)] if (df.object_type[df.track_id == t] == "pedestrian").all()
    )
    rows = df.index[df.track_id == walker][10:18]
    bad = df.copy()
    bad.loc[rows, "velocity_x"] = 0.0
    bad.to_parquet(tracks)
    step = int(df.timestep[rows[0]])
    with pytest.raises(DataFormatError, match=rf"track '{walker}' step {step}: .* exactly one component exactly 0"):
        load_av2_forecasting(root / TRAIN)


def test_a_run_of_one_dictionary_value_is_refused(av2_root, tmp_path):
    """Row 1: zeroed dictionary indices set ~47 rows to the dictionary's first value; on a parked car's
    position that is within its real noise for the physical checks, but no logged track repeats a position."""
    root = _copy_scenarios(av2_root, tmp_path)
    tracks = root / VAL / f"scenario_{VAL}.parquet"
    df = pd.read_parquet(tracks)
    tid = df.track_id[df.object_type == "static"].iloc[0]
    rows = df.index[df.track_id == tid][5:15]
    df.loc[rows, "position_x"] = df.position_x[rows[0]]
    df.to_parquet(tracks)
    step = int(df.timestep[rows[3]])
    with pytest.raises(DataFormatError, match=rf"track '{tid}' step {step}: position value .* repeated exactly over 4"):
        load_av2_forecasting(root / VAL)


def test_damaged_feather_offsets_are_refused_not_a_process_abort(av2_root, tmp_path):
    """Row 4: 64 zeroed bytes at offset 6,144 of a sensor log's annotations (one of the 24 of 314 offsets)
    made pyarrow abort the process in C++ (std::length_error, exit 134, no file named)."""
    log = find_av2_sensor_logs(av2_root)[1]
    copy = tmp_path / log.name
    shutil.copytree(log, copy)
    ann = copy / "annotations.feather"
    intact = ann.read_bytes()
    ann.write_bytes(intact[:6144] + bytes(64) + intact[6144 + 64 :])
    with pytest.raises(DataFormatError, match=f"{ann}: unreadable or truncated feather file .*non-monotonic"):
        load_av2_sensor_log(copy)


@pytest.mark.parametrize(
    ("uuid", "error"),
    [("", "empty or unprintable id ''"), ("\0" * 36, "empty or unprintable id"), ("6e886d52-8b8f", "is not a UUID")],
)
def test_damaged_track_uuids_are_refused(av2_root, tmp_path, uuid, error):
    """Row 5: a corrupted track_uuid column renamed tracks to '' or NUL strings with no error."""
    log = find_av2_sensor_logs(av2_root)[1]
    copy = tmp_path / log.name
    shutil.copytree(log, copy)
    ann_path = copy / "annotations.feather"
    ann = pd.read_feather(ann_path)
    ann.loc[ann.track_uuid == ann.track_uuid.iloc[0], "track_uuid"] = uuid
    ann.to_feather(ann_path)
    with pytest.raises(DataFormatError, match=f"{ann_path}: .*{error}"):
        load_av2_sensor_log(copy)


def test_unknown_sensor_category_is_refused_not_made_static(av2_root, tmp_path):
    log = find_av2_sensor_logs(av2_root)[1]
    copy = tmp_path / log.name
    shutil.copytree(log, copy)
    ann_path = copy / "annotations.feather"
    ann = pd.read_feather(ann_path)
    ann.loc[ann.category == "BUS", "category"] = "BUT"
    ann.to_feather(ann_path)
    with pytest.raises(DataFormatError, match=rf"{ann_path}: unknown categories \['BUT'\]"):
        load_av2_sensor_log(copy)
