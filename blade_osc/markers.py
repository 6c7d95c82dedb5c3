"""The rig drawn for RViz or Foxglove: the simulator's `rig_markers` topic.

A visualization_msgs/MarkerArray in the fixed frame (the URDF's root `base`,
z up, the shaft on the z axis), so the rig can be seen without
robot_state_publisher: the shaft, the rod at the hub's height, its two end
stops at +-L, the bead, and the rod's reaction on the bead as an arrow from
the bead (length = force * force_scale). The geometry is plain arithmetic
(rig_geometry), the message building is separate, so the first is checked
against the model and the second against the message definitions.
"""
from __future__ import annotations

import math

from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from .dynamics import bead_position

NAMESPACE = 'blade_rig'
FRAME = 'base'  # the URDF's root: z up, the shaft on the z axis
SHAFT, ROD, END_STOPS, BEAD, REACTION = range(5)  # marker ids
# rig_geometry's points, flattened in this order for a CdrTemplate.
LINES = ('shaft', 'rod', 'end_stops', 'reaction')
VALUE_COUNT = 3 + 6 * len(LINES)


def rig_geometry(params, theta: float, x: float, z: float, r_y: float, r_z: float,
                 force_scale: float) -> dict:
    """Points of the rig in the fixed frame, m. The rod's frame turns with
    theta: its x axis u = (cos, sin, 0) along the rod, y axis v = (-sin, cos,
    0); the reaction (0, R_y, R_z) of frame `bead` (the rod's axes at the bead) is
    R_y v + R_z k there."""
    cos, sin = math.cos(theta), math.sin(theta)
    hub = (0.0, 0.0, params.shaft_height + z)
    length = params.half_length

    def along_rod(s):
        return (s * cos, s * sin, hub[2])

    bead = bead_position(params, theta, x, z)
    force = (-r_y * sin, r_y * cos, r_z)
    return {'shaft': [(0.0, 0.0, 0.0), hub],
            'rod': [along_rod(-length), along_rod(length)],
            'end_stops': [along_rod(-length), along_rod(length)],
            'bead': bead,
            'reaction': [bead, tuple(b + force_scale * f for b, f in zip(bead, force))]}


def geometry_values(geometry: dict) -> tuple:
    """The geometry as VALUE_COUNT floats: the bead, then each line's two points."""
    values = list(geometry['bead'])
    for name in LINES:
        for point in geometry[name]:
            values.extend(point)
    return tuple(values)


def fill_rig_markers(msg: MarkerArray, stamp: Time, values) -> None:
    """`msg` = rig_markers of the geometry geometry_values() flattened (for cdr_template)."""
    geometry = {'bead': tuple(values[0:3])}
    for i, name in enumerate(LINES):
        start = 3 + 6 * i
        geometry[name] = [tuple(values[start:start + 3]), tuple(values[start + 3:start + 6])]
    msg.markers = rig_markers(geometry, FRAME, stamp).markers


def _marker(marker_id: int, kind: int, frame: str, stamp: Time, points, scale, rgba) -> Marker:
    marker = Marker(ns=NAMESPACE, id=marker_id, type=kind, action=Marker.ADD)
    marker.header.frame_id = frame
    marker.header.stamp = stamp
    marker.pose.orientation.w = 1.0
    marker.scale.x, marker.scale.y, marker.scale.z = scale
    marker.color = ColorRGBA(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])
    marker.points = [Point(x=p[0], y=p[1], z=p[2]) for p in points]
    return marker


def rig_markers(geometry: dict, frame: str, stamp: Time, bead_radius: float = 0.05) -> MarkerArray:
    steel, stop, bead_color, force = ((0.6, 0.6, 0.65, 1.0), (0.8, 0.0, 0.0, 1.0),
                                      (0.9, 0.3, 0.1, 1.0), (0.1, 0.8, 0.2, 1.0))
    bead = _marker(BEAD, Marker.SPHERE, frame, stamp, [], (2 * bead_radius,) * 3, bead_color)
    bead.pose.position = Point(x=geometry['bead'][0], y=geometry['bead'][1],
                               z=geometry['bead'][2])
    return MarkerArray(markers=[
        # LINE_LIST: scale.x is the line width; ARROW with two points: shaft
        # diameter, head diameter, head length (0: RViz's default).
        _marker(SHAFT, Marker.LINE_LIST, frame, stamp, geometry['shaft'], (0.03, 0, 0), steel),
        _marker(ROD, Marker.LINE_LIST, frame, stamp, geometry['rod'], (0.02, 0, 0), steel),
        _marker(END_STOPS, Marker.SPHERE_LIST, frame, stamp, geometry['end_stops'],
                (0.06, 0.06, 0.06), stop),
        bead,
        _marker(REACTION, Marker.ARROW, frame, stamp, geometry['reaction'],
                (0.02, 0.04, 0.0), force),
    ])
