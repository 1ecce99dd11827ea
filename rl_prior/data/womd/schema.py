"""The WOMD ``Scenario`` message schema the reader needs, declared here from the public specification.

Field numbers and types follow ``waymo_open_dataset/protos/scenario.proto`` and ``map.proto`` (package
``waymo.open_dataset``, proto2) of github.com/waymo-research/waymo-open-dataset. The descriptors are built in
Python (``descriptor_pb2``) and turned into classes by the protobuf runtime, so neither TensorFlow, the
``waymo-open-dataset-*`` packages nor ``protoc`` is needed. Fields the reader does not use (lidar, camera
tokens) are left out: the runtime skips them as unknown fields.

Enum fields are declared ``int32`` (the same varint on the wire): a proto2 enum field silently drops values
it does not know, where an ``int32`` keeps them for the reader to reject by name.
"""

from __future__ import annotations

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

PACKAGE = "waymo.open_dataset"
_F = descriptor_pb2.FieldDescriptorProto

# (name, number, type, label, message type or None, oneof index or None)
_OPT, _REP = _F.LABEL_OPTIONAL, _F.LABEL_REPEATED
_D, _FL, _I32, _I64, _B, _S, _M = _F.TYPE_DOUBLE, _F.TYPE_FLOAT, _F.TYPE_INT32, _F.TYPE_INT64, _F.TYPE_BOOL, 0, 0
_S, _M = _F.TYPE_STRING, _F.TYPE_MESSAGE

_MESSAGES: dict[str, list[tuple]] = {
    "MapPoint": [("x", 1, _D, _OPT), ("y", 2, _D, _OPT), ("z", 3, _D, _OPT)],
    "ObjectState": [
        ("center_x", 2, _D, _OPT),
        ("center_y", 3, _D, _OPT),
        ("center_z", 4, _D, _OPT),
        ("length", 5, _FL, _OPT),
        ("width", 6, _FL, _OPT),
        ("height", 7, _FL, _OPT),
        ("heading", 8, _FL, _OPT),
        ("velocity_x", 9, _FL, _OPT),
        ("velocity_y", 10, _FL, _OPT),
        ("valid", 11, _B, _OPT),
    ],
    "Track": [("id", 1, _I32, _OPT), ("object_type", 2, _I32, _OPT), ("states", 3, _M, _REP, "ObjectState")],
    "TrafficSignalLaneState": [
        ("lane", 1, _I64, _OPT),
        ("state", 2, _I32, _OPT),
        ("stop_point", 3, _M, _OPT, "MapPoint"),
    ],
    "DynamicMapState": [("lane_states", 1, _M, _REP, "TrafficSignalLaneState")],
    "RequiredPrediction": [("track_index", 1, _I32, _OPT), ("difficulty", 2, _I32, _OPT)],
    "BoundarySegment": [
        ("lane_start_index", 1, _I32, _OPT),
        ("lane_end_index", 2, _I32, _OPT),
        ("boundary_feature_id", 3, _I64, _OPT),
        ("boundary_type", 4, _I32, _OPT),
    ],
    "LaneNeighbor": [
        ("feature_id", 1, _I64, _OPT),
        ("self_start_index", 2, _I32, _OPT),
        ("self_end_index", 3, _I32, _OPT),
        ("neighbor_start_index", 4, _I32, _OPT),
        ("neighbor_end_index", 5, _I32, _OPT),
        ("boundaries", 6, _M, _REP, "BoundarySegment"),
    ],
    "LaneCenter": [
        ("speed_limit_mph", 1, _D, _OPT),
        ("type", 2, _I32, _OPT),
        ("interpolating", 3, _B, _OPT),
        ("polyline", 8, _M, _REP, "MapPoint"),
        ("entry_lanes", 9, _I64, _REP, None, None, True),
        ("exit_lanes", 10, _I64, _REP, None, None, True),
        ("left_neighbors", 11, _M, _REP, "LaneNeighbor"),
        ("right_neighbors", 12, _M, _REP, "LaneNeighbor"),
        ("left_boundaries", 13, _M, _REP, "BoundarySegment"),
        ("right_boundaries", 14, _M, _REP, "BoundarySegment"),
    ],
    "RoadEdge": [("type", 1, _I32, _OPT), ("polyline", 2, _M, _REP, "MapPoint")],
    "RoadLine": [("type", 1, _I32, _OPT), ("polyline", 2, _M, _REP, "MapPoint")],
    "StopSign": [("lane", 1, _I64, _REP), ("position", 2, _M, _OPT, "MapPoint")],
    "Crosswalk": [("polygon", 1, _M, _REP, "MapPoint")],
    "SpeedBump": [("polygon", 1, _M, _REP, "MapPoint")],
    "Driveway": [("polygon", 1, _M, _REP, "MapPoint")],
    "MapFeature": [
        ("id", 1, _I64, _OPT),
        ("lane", 3, _M, _OPT, "LaneCenter", 0),
        ("road_line", 4, _M, _OPT, "RoadLine", 0),
        ("road_edge", 5, _M, _OPT, "RoadEdge", 0),
        ("stop_sign", 7, _M, _OPT, "StopSign", 0),
        ("crosswalk", 8, _M, _OPT, "Crosswalk", 0),
        ("speed_bump", 9, _M, _OPT, "SpeedBump", 0),
        ("driveway", 10, _M, _OPT, "Driveway", 0),
    ],
    "Scenario": [
        ("timestamps_seconds", 1, _D, _REP),
        ("tracks", 2, _M, _REP, "Track"),
        ("objects_of_interest", 4, _I32, _REP),
        ("scenario_id", 5, _S, _OPT),
        ("sdc_track_index", 6, _I32, _OPT),
        ("dynamic_map_states", 7, _M, _REP, "DynamicMapState"),
        ("map_features", 8, _M, _REP, "MapFeature"),
        ("current_time_index", 10, _I32, _OPT),
        ("tracks_to_predict", 11, _M, _REP, "RequiredPrediction"),
    ],
}
_ONEOFS = {"MapFeature": ["feature_data"]}

# enum values of the specification (the fields are int32, see the module docstring)
TRACK_TYPE_UNSET, TRACK_TYPE_VEHICLE, TRACK_TYPE_PEDESTRIAN, TRACK_TYPE_CYCLIST, TRACK_TYPE_OTHER = range(5)
LANE_TYPE_UNDEFINED, LANE_TYPE_FREEWAY, LANE_TYPE_SURFACE_STREET, LANE_TYPE_BIKE_LANE = range(4)
ROAD_LINE_TYPES = (
    "TYPE_UNKNOWN",
    "TYPE_BROKEN_SINGLE_WHITE",
    "TYPE_SOLID_SINGLE_WHITE",
    "TYPE_SOLID_DOUBLE_WHITE",
    "TYPE_BROKEN_SINGLE_YELLOW",
    "TYPE_BROKEN_DOUBLE_YELLOW",
    "TYPE_SOLID_SINGLE_YELLOW",
    "TYPE_SOLID_DOUBLE_YELLOW",
    "TYPE_PASSING_DOUBLE_YELLOW",
)
LANE_STATES = (
    "LANE_STATE_UNKNOWN",
    "LANE_STATE_ARROW_STOP",
    "LANE_STATE_ARROW_CAUTION",
    "LANE_STATE_ARROW_GO",
    "LANE_STATE_STOP",
    "LANE_STATE_CAUTION",
    "LANE_STATE_GO",
    "LANE_STATE_FLASHING_STOP",
    "LANE_STATE_FLASHING_CAUTION",
)


def _file_descriptor() -> descriptor_pb2.FileDescriptorProto:
    fd = descriptor_pb2.FileDescriptorProto(name="rl_prior/womd_scenario.proto", package=PACKAGE, syntax="proto2")
    for name, fields in _MESSAGES.items():
        msg = fd.message_type.add(name=name)
        for oneof in _ONEOFS.get(name, ()):
            msg.oneof_decl.add(name=oneof)
        for fname, number, ftype, label, *rest in fields:
            type_name, oneof_index, packed = (list(rest) + [None, None, False])[:3]
            field = msg.field.add(name=fname, number=number, type=ftype, label=label)
            if type_name:
                field.type_name = f".{PACKAGE}.{type_name}"
            if oneof_index is not None:
                field.oneof_index = oneof_index
            if packed:
                field.options.packed = True
    return fd


def _classes() -> dict[str, type]:
    pool = descriptor_pool.DescriptorPool()
    pool.Add(_file_descriptor())
    return {
        name: message_factory.GetMessageClass(pool.FindMessageTypeByName(f"{PACKAGE}.{name}")) for name in _MESSAGES
    }


_CLASSES = _classes()
Scenario = _CLASSES["Scenario"]
Track = _CLASSES["Track"]
ObjectState = _CLASSES["ObjectState"]
MapFeature = _CLASSES["MapFeature"]
MapPoint = _CLASSES["MapPoint"]
DynamicMapState = _CLASSES["DynamicMapState"]
TrafficSignalLaneState = _CLASSES["TrafficSignalLaneState"]
