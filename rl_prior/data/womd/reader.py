"""Waymo Open Motion Dataset ``Scenario`` records -> ``Scenario``.

A download holds ``training/``, ``validation/`` and ``testing/`` folders (and ``*_interactive``,
``training_20s``) of TFRecord shards ``*.tfrecord-XXXXX-of-YYYYY``, each record one serialized
``waymo.open_dataset.Scenario``; a single file works too. An item is ``"<file>#<record index>"``.

Tracks: 91 steps at 10 Hz (``current_time_index`` 10: 11 observed, 80 future; the test split logs only the
11), box centre, heading, velocity, validity per step, in metres / radians / m/s; a state marked invalid is
zeroed (the ``Scenario`` contract). The box size is the median over the valid steps. The SDC is the SDV;
``tracks_to_predict`` and ``objects_of_interest`` are kept as the ``track_labels`` of the same names.

Signals: ``dynamic_map_states[t].lane_states`` give a state per lane and step; each such lane is a signal
(``rl_prior.data.womd.map``) and a lane not listed at a step is ``UNKNOWN`` there. States keep their meaning
for the red-light rule (``LANE_STATE_SIGNALS``).
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
from google.protobuf.message import DecodeError, Message

from rl_prior.data.av2_layout import SPLITS
from rl_prior.data.scenario import DEFAULT_BOX_SIZE, SIGNAL_CODE, ActorType, DataFormatError, Scenario
from rl_prior.data.validation import check_tracks
from rl_prior.data.womd import schema
from rl_prior.data.womd.map import WomdMapCounts, womd_lane_graph
from rl_prior.data.womd.tfrecord import num_records, read_record
from rl_prior.geometry import wrap_angle
from rl_prior.maps.lane_graph import SignalState

WOMD_DT = 0.1
LAYOUT = "<root>/training|validation|testing/*.tfrecord-XXXXX-of-YYYYY, a folder of *.tfrecord* files, or one file"
# the official split folders (and their variants) -> the project's split names (``SPLITS``)
SPLIT_FOLDERS: dict[str, str] = {"training": "train", "validation": "val", "testing": "test"}
SPLIT_VARIANTS = ("", "_interactive", "_20s")

TRACK_TYPES: dict[int, ActorType] = {
    schema.TRACK_TYPE_VEHICLE: ActorType.VEHICLE,
    schema.TRACK_TYPE_PEDESTRIAN: ActorType.PEDESTRIAN,
    schema.TRACK_TYPE_CYCLIST: ActorType.CYCLIST,
    schema.TRACK_TYPE_OTHER: ActorType.UNKNOWN,
}

# TrafficSignalLaneState.State -> what it means for entering the lane. Arrows govern exactly the lane they are
# listed for, so they read as the round lights. A flashing red is a stop sign (stop, then proceed): like
# yellow it does not forbid entering unless ``TrafficRulesConfig.yellow_is_red``; a flashing yellow
# (proceed with caution) never forbids it.
LANE_STATE_SIGNALS: dict[int, SignalState] = {
    0: SignalState.UNKNOWN,  # LANE_STATE_UNKNOWN
    1: SignalState.RED,  # LANE_STATE_ARROW_STOP
    2: SignalState.YELLOW,  # LANE_STATE_ARROW_CAUTION
    3: SignalState.GREEN,  # LANE_STATE_ARROW_GO
    4: SignalState.RED,  # LANE_STATE_STOP
    5: SignalState.YELLOW,  # LANE_STATE_CAUTION
    6: SignalState.GREEN,  # LANE_STATE_GO
    7: SignalState.YELLOW,  # LANE_STATE_FLASHING_STOP
    8: SignalState.GREEN,  # LANE_STATE_FLASHING_CAUTION
}
_SIGNAL_CODES = {state: SIGNAL_CODE[signal] for state, signal in LANE_STATE_SIGNALS.items()}
_ITEM = re.compile(r"^(?P<path>.+)#(?P<record>\d+)$")


def folder_split(folder: str) -> str:
    """The project split (``train`` / ``val`` / ``test``) of a WOMD split folder's name, else ``""``."""
    for name, split in SPLIT_FOLDERS.items():
        if folder in {name + v for v in SPLIT_VARIANTS}:
            return split
    return ""


def split_of(path: str | Path) -> str:
    """The project split of a shard (or item) from its folder's name, else ``""``."""
    return folder_split(Path(path).parent.name)


def parse_item(item: str) -> tuple[Path, int]:
    """``"<file>#<record>"`` -> (file, record index); a bare file path is record 0."""
    m = _ITEM.match(str(item))
    return (Path(m["path"]), int(m["record"])) if m else (Path(item), 0)


def _shards(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.is_file() and ".tfrecord" in p.name and not p.name.startswith("."))


def find_womd(root: str | Path, splits: tuple[str, ...] = SPLITS) -> list[str]:
    """Items ``"<file>#<record>"`` under ``root``: a full download's ``<split folder>/`` shards (only those
    whose split is in ``splits``), else the ``*.tfrecord*`` files of ``root``, or ``root`` itself if a file.
    Sorted by file, then record. A file whose framing breaks lists its broken record too (it fails to load,
    naming file and record, so a cache build counts it)."""
    root = Path(root)
    if root.is_file():
        files = [root]
    elif root.is_dir():
        split_dirs = [d for d in sorted(root.iterdir()) if d.is_dir() and folder_split(d.name)]
        if split_dirs:
            chosen = [d for d in split_dirs if folder_split(d.name) in splits]
            if not chosen:
                found = [d.name for d in split_dirs]
                raise DataFormatError(f"{root}: no WOMD folder of the splits {list(splits)} (found {found})")
            files = [f for d in chosen for f in _shards(d)]
        else:
            files = _shards(root)
        if not files:
            raise DataFormatError(f"{root}: no TFRecord files; expected layout {LAYOUT}")
    else:
        raise DataFormatError(f"{root}: WOMD root not found")
    return [f"{f}#{k}" for f in files for k in range(num_records(f))]


def input_files(item: str) -> list[Path]:
    """The file ``load_womd(item)`` reads, for the cache's content identity."""
    return [parse_item(item)[0]]


def load_womd(item: str, *, return_counts: bool = False) -> Scenario | tuple[Scenario, WomdMapCounts]:
    """Read one WOMD scenario, ``"<file>#<record>"`` (a bare path: record 0).

    Raises:
        DataFormatError / MapFormatError: naming the file and the record (framing or CRC, protobuf decoding,
            inconsistent tracks, implausible values).
    """
    path, k = parse_item(item)
    data = read_record(path, k)
    where = f"{path}: record {k}"
    msg = schema.Scenario()
    try:
        msg.ParseFromString(data)
    except DecodeError as err:
        raise DataFormatError(f"{where}: not a WOMD Scenario message ({err})") from err
    scenario, counts = scenario_from_proto(msg, where, path=f"{path}#{k}", split=split_of(path))
    return (scenario, counts) if return_counts else scenario


def _signal_states(where: str, msg: Message, num_steps: int) -> tuple[dict[int, np.ndarray], dict[int, np.ndarray]]:
    """(lane id -> ``[T]`` int8 signal codes, lane id -> stop point ``[2]``) from ``dynamic_map_states``."""
    states: dict[int, np.ndarray] = {}
    stops: dict[int, np.ndarray] = {}
    unknown = SIGNAL_CODE[SignalState.UNKNOWN]
    for t, dyn in enumerate(msg.dynamic_map_states):
        for ls in dyn.lane_states:
            code = _SIGNAL_CODES.get(ls.state)
            if code is None:
                raise DataFormatError(f"{where}: step {t}: lane {ls.lane}: unknown traffic signal state {ls.state}")
            lane = int(ls.lane)
            if lane not in states:
                states[lane] = np.full(num_steps, unknown, dtype=np.int8)
                stops[lane] = np.array([ls.stop_point.x, ls.stop_point.y])
            states[lane][t] = code
    return states, stops


def _median_box(sizes: np.ndarray, valid: np.ndarray, types: np.ndarray) -> np.ndarray:
    """Per track, the median (length, width) ``[A, 2]`` over its valid steps of ``sizes [A, T, 2]`` (one sort,
    not a call per track); ``DEFAULT_BOX_SIZE`` of its type for a track never valid."""
    n = valid.sum(1)
    ordered = np.sort(np.where(valid[..., None], sizes, np.inf), axis=1)  # valid values first
    lo, hi = np.maximum(n - 1, 0) // 2, n // 2
    rows = np.arange(len(n))
    median = 0.5 * (ordered[rows, lo] + ordered[rows, np.minimum(hi, sizes.shape[1] - 1)])
    default = np.array([DEFAULT_BOX_SIZE[ActorType(k)] for k in types], dtype=np.float64).reshape(-1, 2)
    return np.where((n > 0)[:, None], median, default)


def scenario_from_proto(msg: Message, where: str, path: str = "", split: str = "") -> tuple[Scenario, WomdMapCounts]:
    """A parsed ``schema.Scenario`` message -> (``Scenario``, what the map conversion dropped)."""
    times = np.asarray(msg.timestamps_seconds, dtype=np.float64)
    t = len(times)
    if t < 2:
        raise DataFormatError(f"{where}: {t} timestamps; a scenario needs at least 2")
    steps = np.diff(times)
    if not np.all(np.abs(steps - WOMD_DT) < 0.01):
        raise DataFormatError(
            f"{where}: timestamps are not {WOMD_DT} s apart (steps {steps.min():.3f}..{steps.max():.3f})"
        )
    if len(msg.dynamic_map_states) not in (0, t):
        raise DataFormatError(f"{where}: {len(msg.dynamic_map_states)} dynamic map states for {t} steps")
    a = len(msg.tracks)
    if a == 0:
        raise DataFormatError(f"{where}: no tracks")
    values = np.zeros((a, t, 7))
    valid = np.zeros((a, t), dtype=bool)
    types = np.zeros(a, dtype=np.int8)
    track_ids = []
    for i, track in enumerate(msg.tracks):
        states = track.states
        if len(states) != t:
            raise DataFormatError(f"{where}: track {track.id}: {len(states)} states for {t} timestamps")
        kind = TRACK_TYPES.get(track.object_type)
        if kind is None:
            raise DataFormatError(f"{where}: track {track.id}: object type {track.object_type} (unset or unknown)")
        types[i] = kind
        track_ids.append(str(track.id))
        ok = [s.valid for s in states]
        valid[i] = ok
        # only valid states are read field by field (a WOMD track is valid at about a third of its steps)
        rows = [
            (s.center_x, s.center_y, s.heading, s.velocity_x, s.velocity_y, s.length, s.width)
            for s, v in zip(states, ok, strict=True)
            if v
        ]
        if rows:
            values[i, valid[i]] = rows
    if len(set(track_ids)) != a:
        raise DataFormatError(f"{where}: duplicate track ids")
    if not np.isfinite(values).all():
        bad = np.argwhere(~np.isfinite(values).all(-1))[0]
        raise DataFormatError(f"{where}: track {track_ids[bad[0]]} step {bad[1]}: non-finite state")
    positions, velocities = values[..., 0:2], values[..., 3:5]
    # the spec says [-pi, pi), the real records hold headings beyond it (5.03 rad in the shared sample): wrapped
    headings = np.where(valid, wrap_angle(values[..., 2]), 0.0)
    box_sizes = _median_box(values[..., 5:7], valid, types)
    if (box_sizes <= 0).any():
        i = int(np.flatnonzero((box_sizes <= 0).any(1))[0])
        raise DataFormatError(f"{where}: track {track_ids[i]}: non-positive box size {box_sizes[i].tolist()}")
    # auto-labelled boxes (pedestrians above all) flip their heading between steps, as AV2's sensor cuboids
    check_tracks(where, track_ids, positions, headings, valid, WOMD_DT, velocities, heading_steps=False)

    sdv = int(msg.sdc_track_index)
    if not 0 <= sdv < a:
        raise DataFormatError(f"{where}: sdc_track_index {sdv} out of range for {a} tracks")
    current = int(msg.current_time_index)
    if not 0 <= current < t:
        raise DataFormatError(f"{where}: current_time_index {current} out of range for {t} steps")
    predict = np.zeros(a, dtype=bool)
    for req in msg.tracks_to_predict:
        if not 0 <= req.track_index < a:
            raise DataFormatError(f"{where}: tracks_to_predict index {req.track_index} out of range for {a} tracks")
        predict[req.track_index] = True
    row_of = {int(tid): i for i, tid in enumerate(track_ids)}
    interest = np.zeros(a, dtype=bool)
    for tid in msg.objects_of_interest:
        if tid not in row_of:
            raise DataFormatError(f"{where}: objects_of_interest names track {tid}, which is not in the scenario")
        interest[row_of[tid]] = True

    states, stops = _signal_states(where, msg, t)
    graph, counts = womd_lane_graph(where, msg.map_features, stops)
    if not graph.segments:
        raise DataFormatError(f"{where}: the map has no lanes")
    scenario = Scenario(
        scenario_id=str(msg.scenario_id),
        source="womd",
        city="",
        dt=WOMD_DT,
        track_ids=track_ids,
        actor_types=types,
        positions=positions.copy(),
        headings=headings,
        velocities=velocities.copy(),
        box_sizes=box_sizes,
        valid=valid,
        sdv_index=sdv,
        lane_graph=graph,
        signal_states={lane: codes for lane, codes in states.items() if lane in graph.signals},
        observed_steps=current + 1,
        split=split,
        path=path,
        track_labels={"tracks_to_predict": predict, "objects_of_interest": interest},
    )
    return scenario, counts
