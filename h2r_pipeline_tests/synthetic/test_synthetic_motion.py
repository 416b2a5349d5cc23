"""Behaviour of the hand motion scripts: easing, Bezier segments and rigid object attachment."""

from __future__ import annotations

import numpy as np
import pybullet as p
import pytest

from h2r_pipeline.synthetic import hand as hand_mod
from h2r_pipeline.synthetic.motion import HandPose, Script, object_track, smoothstep
from h2r_pipeline.synthetic.scene import Camera


def test_smoothstep_starts_and_ends_at_rest():
    assert smoothstep(0.0) == 0.0 and smoothstep(1.0) == 1.0
    eps = 1e-4
    assert smoothstep(eps) / eps < 1e-2  # zero slope at both ends
    assert (1.0 - smoothstep(1.0 - eps)) / eps < 1e-2
    assert smoothstep(0.5) == pytest.approx(0.5)


def test_script_passes_through_its_waypoints_and_holds_at_the_ends():
    a = HandPose(np.zeros(3), 0.0)
    b = HandPose(np.array([0.2, 0.0, 0.1]), 0.5, closure=1.0)
    s = Script(a).go(b, 1.0, bulge=(0.0, 0.05, 0.0)).wait(0.5)
    assert s.duration == pytest.approx(1.5)
    np.testing.assert_allclose(s.sample(-1.0).pos, a.pos)
    np.testing.assert_allclose(s.sample(1.0).pos, b.pos)
    np.testing.assert_allclose(s.sample(9.0).pos, b.pos)
    assert s.sample(0.5).pos[1] > 0.02  # the curve bows out towards the bulge
    assert s.sample(0.5).closure == pytest.approx(0.5)


def test_stretched_script_scales_times_and_events():
    s = Script(HandPose(np.zeros(3), 0.0)).go(HandPose(np.ones(3), 0.0), 1.0).attach()
    t = s.stretched(2.0, 0.5)
    assert t.duration == pytest.approx(2.5) and t.events == [(2.5, "attach")]
    np.testing.assert_allclose(t.sample(1.5).pos, s.sample(0.5).pos)


def test_attached_object_moves_rigidly_with_the_hand_and_stays_after_release():
    grasp = HandPose(np.array([0.0, 0.0, 0.05]), 0.3)
    up = grasp.moved((0.1, 0.0, 0.15))
    s = Script(grasp).wait(0.2).attach().go(up, 1.0).detach().go(grasp, 1.0)
    times = np.array([0.0, 0.2, 0.7, 1.2, 2.2])
    track = object_track(s, times, (0.01, 0.0, 0.02), (0.0, 0.0, 0.0, 1.0))
    np.testing.assert_allclose(track[0][0], (0.01, 0.0, 0.02), atol=1e-9)
    np.testing.assert_allclose(np.subtract(track[3][0], track[0][0]), (0.1, 0.0, 0.15), atol=1e-6)
    np.testing.assert_allclose(track[4][0], track[3][0], atol=1e-9)  # left where it was put


def test_fingertips_drop_further_as_the_hand_closes():
    drops = [hand_mod.fingertip_drop(c) for c in (0.0, 0.3, 0.6)]
    assert drops == sorted(drops) and drops[0] < 0.03 < drops[2]
    c = hand_mod.closure_for_drop(0.05)
    assert hand_mod.fingertip_drop(c) >= 0.05 > hand_mod.fingertip_drop(c - 0.02)


def test_camera_projection_and_rays_agree_and_image_right_points_right():
    cam = Camera((0.0, -0.5, 0.4), (0.0, 0.0, 0.0), 55.0, 160, 120)
    centre = cam.project(np.array([[0.0, 0.0, 0.0]]))[0]
    np.testing.assert_allclose(centre, (80, 60), atol=1e-6)
    pt = cam.ray_to_plane(30.0, 90.0, 0.05)
    np.testing.assert_allclose(cam.project(pt[None])[0], (30.0, 90.0), atol=1e-6)
    right = cam.image_right()
    assert cam.project((0.05 * right)[None])[0][0] > 80
    assert cam.in_view(np.zeros((1, 3))) and not cam.in_view(np.array([[2.0, 0.0, 0.0]]))


def test_hand_proxy_closes_its_fingers():
    cid = p.connect(p.DIRECT)
    try:
        h = hand_mod.HandProxy(cid)
        orn = (0.0, 0.0, 0.0, 1.0)
        h.set_pose((0.0, 0.0, 0.3), orn, 0.0)
        open_lo = p.getAABB(h.body, h.joints.distal[1], physicsClientId=cid)[0][2]
        h.set_pose((0.0, 0.0, 0.3), orn, 1.0)
        closed_lo = p.getAABB(h.body, h.joints.distal[1], physicsClientId=cid)[0][2]
        assert closed_lo < open_lo - 0.03
    finally:
        p.disconnect(cid)
