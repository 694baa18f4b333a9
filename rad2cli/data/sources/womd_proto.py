# Message schema derived from the Waymo Open Dataset's public protos
# (src/waymo_open_dataset/protos/scenario.proto and map.proto,
# https://github.com/waymo-research/waymo-open-dataset):
#
# Copyright 2021 The Waymo Open Dataset Authors.
#
# Licensed under the Apache License, Version 2.0 (the "License");
# you may not use this file except in compliance with the License.
# You may obtain a copy of the License at
#
#     http://www.apache.org/licenses/LICENSE-2.0
#
# Unless required by applicable law or agreed to in writing, software
# distributed under the License is distributed on an "AS IS" BASIS,
# WITHOUT WARRANTIES OR CONDITIONS OF ANY KIND, either express or implied.
# See the License for the specific language governing permissions and
# limitations under the License.
"""``waymo.open_dataset.Scenario`` and its map messages as ``protobuf`` classes, no protoc.

The two ``.proto`` files are written out below as ``FileDescriptorProto`` tables (same
package, message names, field names, numbers, labels, types and options as the public
proto2 schema) and loaded into a private descriptor pool, so an installed
``waymo_open_dataset`` package can never clash with them. Parsing, proto2 defaults,
packed and unpacked repeated fields, oneofs and unknown fields are the protobuf
library's job.

Left out: ``Scenario.compressed_frame_laser_data`` (12) and ``frame_camera_tokens``
(13), whose messages live in two further protos; records that carry them still parse,
the bytes are kept as unknown fields.
"""

from __future__ import annotations

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

PACKAGE = "waymo.open_dataset"
_F = descriptor_pb2.FieldDescriptorProto
_OPT, _REP = _F.LABEL_OPTIONAL, _F.LABEL_REPEATED
_SCALARS = {"double": _F.TYPE_DOUBLE, "float": _F.TYPE_FLOAT, "int32": _F.TYPE_INT32, "int64": _F.TYPE_INT64,
            "bool": _F.TYPE_BOOL, "string": _F.TYPE_STRING}

# message → fields (label, type, name, number[, options]); a type that is not a scalar is
# a message (or an enum, listed in _ENUMS) of the package, "Outer.Inner" for nested ones.
# "oneof:NAME" as the option puts the field in that oneof; "packed" sets [packed = true].
_MAP_MESSAGES: dict[str, list[tuple]] = {
    "Map": [(_REP, "MapFeature", "map_features", 1), (_REP, "DynamicState", "dynamic_states", 2)],
    "DynamicState": [(_OPT, "double", "timestamp_seconds", 1), (_REP, "TrafficSignalLaneState", "lane_states", 2)],
    "TrafficSignalLaneState": [(_OPT, "int64", "lane", 1), (_OPT, "TrafficSignalLaneState.State", "state", 2),
                               (_OPT, "MapPoint", "stop_point", 3)],
    "MapFeature": [(_OPT, "int64", "id", 1),
                   (_OPT, "LaneCenter", "lane", 3, "oneof:feature_data"),
                   (_OPT, "RoadLine", "road_line", 4, "oneof:feature_data"),
                   (_OPT, "RoadEdge", "road_edge", 5, "oneof:feature_data"),
                   (_OPT, "StopSign", "stop_sign", 7, "oneof:feature_data"),
                   (_OPT, "Crosswalk", "crosswalk", 8, "oneof:feature_data"),
                   (_OPT, "SpeedBump", "speed_bump", 9, "oneof:feature_data"),
                   (_OPT, "Driveway", "driveway", 10, "oneof:feature_data")],
    "MapPoint": [(_OPT, "double", "x", 1), (_OPT, "double", "y", 2), (_OPT, "double", "z", 3)],
    "BoundarySegment": [(_OPT, "int32", "lane_start_index", 1), (_OPT, "int32", "lane_end_index", 2),
                        (_OPT, "int64", "boundary_feature_id", 3),
                        (_OPT, "RoadLine.RoadLineType", "boundary_type", 4)],
    "LaneNeighbor": [(_OPT, "int64", "feature_id", 1), (_OPT, "int32", "self_start_index", 2),
                     (_OPT, "int32", "self_end_index", 3), (_OPT, "int32", "neighbor_start_index", 4),
                     (_OPT, "int32", "neighbor_end_index", 5), (_REP, "BoundarySegment", "boundaries", 6)],
    "LaneCenter": [(_OPT, "double", "speed_limit_mph", 1), (_OPT, "LaneCenter.LaneType", "type", 2),
                   (_OPT, "bool", "interpolating", 3), (_REP, "MapPoint", "polyline", 8),
                   (_REP, "int64", "entry_lanes", 9, "packed"), (_REP, "int64", "exit_lanes", 10, "packed"),
                   (_REP, "BoundarySegment", "left_boundaries", 13), (_REP, "BoundarySegment", "right_boundaries", 14),
                   (_REP, "LaneNeighbor", "left_neighbors", 11), (_REP, "LaneNeighbor", "right_neighbors", 12)],
    "RoadEdge": [(_OPT, "RoadEdge.RoadEdgeType", "type", 1), (_REP, "MapPoint", "polyline", 2)],
    "RoadLine": [(_OPT, "RoadLine.RoadLineType", "type", 1), (_REP, "MapPoint", "polyline", 2)],
    "StopSign": [(_REP, "int64", "lane", 1), (_OPT, "MapPoint", "position", 2)],
    "Crosswalk": [(_REP, "MapPoint", "polygon", 1)],
    "SpeedBump": [(_REP, "MapPoint", "polygon", 1)],
    "Driveway": [(_REP, "MapPoint", "polygon", 1)],
}
_SCENARIO_MESSAGES: dict[str, list[tuple]] = {
    "ObjectState": [(_OPT, "double", "center_x", 2), (_OPT, "double", "center_y", 3), (_OPT, "double", "center_z", 4),
                    (_OPT, "float", "length", 5), (_OPT, "float", "width", 6), (_OPT, "float", "height", 7),
                    (_OPT, "float", "heading", 8), (_OPT, "float", "velocity_x", 9), (_OPT, "float", "velocity_y", 10),
                    (_OPT, "bool", "valid", 11)],
    "Track": [(_OPT, "int32", "id", 1), (_OPT, "Track.ObjectType", "object_type", 2),
              (_REP, "ObjectState", "states", 3)],
    "DynamicMapState": [(_REP, "TrafficSignalLaneState", "lane_states", 1)],
    "RequiredPrediction": [(_OPT, "int32", "track_index", 1),
                           (_OPT, "RequiredPrediction.DifficultyLevel", "difficulty", 2)],
    "Scenario": [(_OPT, "string", "scenario_id", 5), (_REP, "double", "timestamps_seconds", 1),
                 (_OPT, "int32", "current_time_index", 10), (_REP, "Track", "tracks", 2),
                 (_REP, "DynamicMapState", "dynamic_map_states", 7), (_REP, "MapFeature", "map_features", 8),
                 (_OPT, "int32", "sdc_track_index", 6), (_REP, "int32", "objects_of_interest", 4),
                 (_REP, "RequiredPrediction", "tracks_to_predict", 11)],
}
_RESERVED = {"Scenario": [9]}

# Nested enums: "Outer.Inner" → value names in number order (0, 1, ...).
_ENUMS: dict[str, list[str]] = {
    "TrafficSignalLaneState.State": [
        "LANE_STATE_UNKNOWN", "LANE_STATE_ARROW_STOP", "LANE_STATE_ARROW_CAUTION", "LANE_STATE_ARROW_GO",
        "LANE_STATE_STOP", "LANE_STATE_CAUTION", "LANE_STATE_GO", "LANE_STATE_FLASHING_STOP",
        "LANE_STATE_FLASHING_CAUTION"],
    "LaneCenter.LaneType": ["TYPE_UNDEFINED", "TYPE_FREEWAY", "TYPE_SURFACE_STREET", "TYPE_BIKE_LANE"],
    "RoadEdge.RoadEdgeType": ["TYPE_UNKNOWN", "TYPE_ROAD_EDGE_BOUNDARY", "TYPE_ROAD_EDGE_MEDIAN"],
    "RoadLine.RoadLineType": [
        "TYPE_UNKNOWN", "TYPE_BROKEN_SINGLE_WHITE", "TYPE_SOLID_SINGLE_WHITE", "TYPE_SOLID_DOUBLE_WHITE",
        "TYPE_BROKEN_SINGLE_YELLOW", "TYPE_BROKEN_DOUBLE_YELLOW", "TYPE_SOLID_SINGLE_YELLOW",
        "TYPE_SOLID_DOUBLE_YELLOW", "TYPE_PASSING_DOUBLE_YELLOW"],
    "Track.ObjectType": ["TYPE_UNSET", "TYPE_VEHICLE", "TYPE_PEDESTRIAN", "TYPE_CYCLIST", "TYPE_OTHER"],
    "RequiredPrediction.DifficultyLevel": ["NONE", "LEVEL_1", "LEVEL_2"],
}


def _file(name: str, messages: dict[str, list[tuple]], deps: list[str]) -> descriptor_pb2.FileDescriptorProto:
    fd = descriptor_pb2.FileDescriptorProto(name=name, package=PACKAGE, syntax="proto2", dependency=deps)
    for msg_name, fields in messages.items():
        msg = fd.message_type.add(name=msg_name)
        for enum_path, values in _ENUMS.items():
            outer, inner = enum_path.split(".")
            if outer == msg_name:
                enum = msg.enum_type.add(name=inner)
                for number, value in enumerate(values):
                    enum.value.add(name=value, number=number)
        oneofs: list[str] = []
        for label, type_name, field_name, number, *opts in fields:
            field = msg.field.add(name=field_name, number=number, label=label)
            if type_name in _SCALARS:
                field.type = _SCALARS[type_name]
            else:
                field.type = _F.TYPE_ENUM if type_name in _ENUMS else _F.TYPE_MESSAGE
                field.type_name = f".{PACKAGE}.{type_name}"
            for opt in opts:
                if opt == "packed":
                    field.options.packed = True
                elif opt.startswith("oneof:"):
                    oneof = opt.split(":", 1)[1]
                    if oneof not in oneofs:
                        oneofs.append(oneof)
                        msg.oneof_decl.add(name=oneof)
                    field.oneof_index = oneofs.index(oneof)
        for number in _RESERVED.get(msg_name, []):
            msg.reserved_range.add(start=number, end=number + 1)
    return fd


MAP_PROTO = "waymo_open_dataset/protos/map.proto"
SCENARIO_PROTO = "waymo_open_dataset/protos/scenario.proto"

POOL = descriptor_pool.DescriptorPool()
POOL.Add(_file(MAP_PROTO, _MAP_MESSAGES, []))
POOL.Add(_file(SCENARIO_PROTO, _SCENARIO_MESSAGES, [MAP_PROTO]))


def message_class(name: str):
    """The generated message class of ``waymo.open_dataset.<name>``."""
    return message_factory.GetMessageClass(POOL.FindMessageTypeByName(f"{PACKAGE}.{name}"))


Scenario = message_class("Scenario")
Track = message_class("Track")
ObjectState = message_class("ObjectState")
MapFeature = message_class("MapFeature")
MapPoint = message_class("MapPoint")
