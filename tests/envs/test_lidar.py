"""Pseudo-lidar against hand-computed cases (spec §7.2), wrap-around and aliasing included."""

import numpy as np
import pytest

from envs_mjx.lidar import pseudo_lidar

W = 2 * np.pi / 16
EYE = np.eye(3, dtype=np.float32)
ORIGIN = np.array([0.0, 0.0, 0.1], np.float32)


def at(angle, dist):
    return np.array([[dist * np.cos(angle), dist * np.sin(angle)]], np.float32)


def rot(yaw):
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]], np.float32)


def test_straight_ahead_aliases_fully_into_previous_bin():
    obs = np.asarray(pseudo_lidar(ORIGIN, EYE, at(0.0, 1.0)))
    expected = np.zeros(16)
    expected[0] = 2 / 3  # (3 - 1) / 3
    expected[15] = 2 / 3  # a = 0 -> (1 - a) * sensor into bin k - 1 (wraps to 15)
    np.testing.assert_allclose(obs, expected, atol=1e-6)


def test_mid_bin_splits_half_each_way():
    obs = np.asarray(pseudo_lidar(ORIGIN, EYE, at(2.5 * W, 1.5)))
    s = 0.5
    expected = np.zeros(16)
    expected[2], expected[1], expected[3] = s, 0.5 * s, 0.5 * s
    np.testing.assert_allclose(obs, expected, atol=1e-5)


def test_wrap_around_negative_angle():
    angle = -0.25 * W  # = 2*pi - W/4 -> bin 15, a = 0.75
    obs = np.asarray(pseudo_lidar(ORIGIN, EYE, at(angle, 0.6)))
    s = 0.8
    expected = np.zeros(16)
    expected[15], expected[0], expected[14] = s, 0.75 * s, 0.25 * s
    np.testing.assert_allclose(obs, expected, atol=1e-5)


def test_no_alias_and_out_of_range():
    obs = np.asarray(pseudo_lidar(ORIGIN, EYE, at(5.3 * W, 2.0), alias=False))
    expected = np.zeros(16)
    expected[5] = 1 / 3
    np.testing.assert_allclose(obs, expected, atol=1e-6)
    assert np.all(np.asarray(pseudo_lidar(ORIGIN, EYE, at(1.0, 3.5))) == 0)


def test_robot_frame_rotation_and_offset():
    yaw = np.pi / 2
    robot = np.array([1.0, -1.0, 0.1], np.float32)
    point = np.array([[1.0, 0.0]], np.float32)  # 1 m along world +y = straight ahead of the robot
    obs = np.asarray(pseudo_lidar(robot, rot(yaw), point, alias=False))
    assert obs[0] == pytest.approx(2 / 3, abs=1e-5) and np.count_nonzero(obs) == 1


def test_max_over_objects_and_3d_points():
    pts = np.array([[1.0, 0.01, 0.5], [2.0, 0.01, 0.0]], np.float32)  # z ignored
    obs = np.asarray(pseudo_lidar(ORIGIN, EYE, pts, alias=False))
    assert obs[0] == pytest.approx(2 / 3, abs=1e-4) and np.count_nonzero(obs) == 1
