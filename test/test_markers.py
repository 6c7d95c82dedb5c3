"""rig_markers: the rig drawn in the fixed frame, checked against the model
(geometry) and against what the sim publishes on joint_states and
reaction_wrench with the same stamp (a real sim process)."""
from __future__ import annotations

import math
import random
import xml.etree.ElementTree as ElementTree

import numpy as np
import pytest

import conftest
from blade_osc.dynamics import bead_position
from blade_osc.params import RigParams
from blade_osc.scenarios import load_scenario

markers = pytest.importorskip('blade_osc.markers')


def test_geometry_is_the_models():
    rng = random.Random(3)
    for _ in range(200):
        params = RigParams(half_length=rng.uniform(0.1, 5.0), shaft_height=rng.uniform(0, 5))
        theta, x = rng.uniform(-20, 20), rng.uniform(-params.half_length, params.half_length)
        z, r_y, r_z, scale = (rng.uniform(-1, 1), rng.uniform(-50, 50), rng.uniform(-50, 50),
                              rng.uniform(0.0, 0.2))
        g = markers.rig_geometry(params, theta, x, z, r_y, r_z, scale)
        assert g['bead'] == pytest.approx(bead_position(params, theta, x, z), abs=1e-12)
        rod = np.array(g['rod'])
        assert np.linalg.norm(rod[1] - rod[0]) == pytest.approx(2 * params.half_length)
        assert rod[:, 2] == pytest.approx([params.shaft_height + z] * 2)  # level, at the hub
        assert rod.mean(axis=0) == pytest.approx([0, 0, params.shaft_height + z])
        # The +L end lies along the rod's x axis (cos, sin): where x > 0 puts the bead.
        assert rod[1][:2] == pytest.approx(params.half_length * np.array(
            [math.cos(theta), math.sin(theta)]))
        assert g['end_stops'] == g['rod']
        assert g['shaft'] == [(0, 0, 0), (0, 0, params.shaft_height + z)]
        start, end = (np.array(p) for p in g['reaction'])
        assert start == pytest.approx(g['bead'])
        # Frame `rod` to the fixed frame: a rotation by theta about z.
        rotation = np.array([[math.cos(theta), -math.sin(theta), 0],
                             [math.sin(theta), math.cos(theta), 0], [0, 0, 1]])
        assert end - start == pytest.approx(scale * rotation @ [0.0, r_y, r_z], abs=1e-12)


def test_messages_and_the_urdf_root_frame():
    params = RigParams()
    g = markers.rig_geometry(params, 0.3, 0.2, -0.1, 1.0, 9.0, 0.05)
    stamp = markers.Time(sec=3, nanosec=4)
    array = markers.rig_markers(g, 'base', stamp)
    kinds = {m.id: m.type for m in array.markers}
    Marker = markers.Marker
    assert kinds == {markers.SHAFT: Marker.LINE_LIST, markers.ROD: Marker.LINE_LIST,
                     markers.END_STOPS: Marker.SPHERE_LIST, markers.BEAD: Marker.SPHERE,
                     markers.REACTION: Marker.ARROW}
    for marker in array.markers:
        assert marker.header.frame_id == 'base' and marker.header.stamp == stamp
        assert marker.ns == markers.NAMESPACE and marker.action == Marker.ADD
        assert marker.color.a == 1.0 and marker.pose.orientation.w == 1.0
    bead = next(m for m in array.markers if m.id == markers.BEAD)
    assert (bead.pose.position.x, bead.pose.position.y, bead.pose.position.z) == g['bead']
    # What the sim packs (cdr_template) is this message.
    filled = markers.MarkerArray()
    markers.fill_rig_markers(filled, stamp, markers.geometry_values(g))
    assert filled == array
    # 'base' is the URDF's root: the link that is nobody's child.
    urdf = ElementTree.parse(conftest.REPO / 'urdf' / 'blade_rig.urdf').getroot()
    children = {j.find('child').get('link') for j in urdf.iter('joint')}
    roots = {link.get('name') for link in urdf.iter('link')} - children
    assert roots == {'base'}


def test_sim_publishes_markers_of_its_published_state(tmp_path):
    from geometry_msgs.msg import WrenchStamped
    from sensor_msgs.msg import JointState
    from visualization_msgs.msg import MarkerArray

    from ros_processes import Probe, Processes, sim, stamp_s, wait_until

    processes, probe = Processes(), None
    try:
        rig = processes.start(sim(tmp_path, 'transient_i', '-p', 'marker_rate:=50.0',
                                  '-p', 'marker_force_scale:=0.1', '-p', 'duration:=2.0'))
        probe = Probe('marker_probe')
        for msg_type, topic in ((MarkerArray, '/rig_markers'), (JointState, '/joint_states'),
                                (WrenchStamped, '/reaction_wrench')):
            probe.watch(msg_type, topic)
        probe.unpause_sim()
        conftest.assert_loopback_only([rig.pid])
        wait_until(lambda: len(probe.messages('/rig_markers')) >= 20, '20 marker arrays',
                   alive=processes.assert_alive)
        joints = {stamp_s(m.header.stamp): m for m in probe.messages('/joint_states')}
        wrenches = {stamp_s(m.header.stamp): m for m in probe.messages('/reaction_wrench')}
        params = load_scenario('transient_i').params
        checked = 0
        for array in probe.messages('/rig_markers'):
            stamp = stamp_s(array.markers[0].header.stamp)
            if stamp not in joints or stamp not in wrenches:
                continue  # a sample from before the probe's subscriptions matched
            theta, x, z = joints[stamp].position
            force = wrenches[stamp].wrench.force
            expected = markers.rig_geometry(params, theta, x, z, force.y, force.z, 0.1)
            by_id = {m.id: m for m in array.markers}
            bead = by_id[markers.BEAD].pose.position
            assert (bead.x, bead.y, bead.z) == pytest.approx(expected['bead'], abs=1e-12)
            arrow = [(p.x, p.y, p.z) for p in by_id[markers.REACTION].points]
            assert np.array(arrow) == pytest.approx(np.array(expected['reaction']), abs=1e-12)
            assert all(m.header.frame_id == 'base' for m in array.markers)
            checked += 1
        assert checked >= 10
        # A view at 50 Hz of wall time, not one per state sample (100 Hz of sim time).
        stamps = [stamp_s(a.markers[0].header.stamp) for a in probe.messages('/rig_markers')]
        assert len(set(stamps)) >= 10
    finally:
        if probe is not None:
            probe.close()
        processes.stop_all()
