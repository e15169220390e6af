"""The plant simulators: truth models and their imperfections."""

from __future__ import annotations

import math

import pytest

from candrive.kinematics import Pose
from candrive.kinematics.articulated import front_radius
from candrive.odometry import wrap_increment
from candrive.sim.plants import (
    ArticulatedPlant,
    DiffPlant,
    articulated_plant_params,
    diff_plant_params,
)
from tests.conftest import config_of

ROBOT = config_of("differential").robot
ART_ROBOT = config_of("articulated").robot


def test_straight_drive_and_counts() -> None:
    p = DiffPlant(diff_plant_params(ROBOT))
    p.command(0.0, 0.5, 0.5)
    p.advance(0.2)
    p.command(0.2, 0.5, 0.5)
    p.advance(0.4)
    assert p.pose.x == pytest.approx(0.2, abs=1e-9) and p.pose.theta == 0.0
    assert p.raw_counts() == (2000, 2000) or p.raw_counts() == (1999, 1999)


def test_watchdog_stops_the_wheels() -> None:
    p = DiffPlant(diff_plant_params(ROBOT, watchdog_s=0.1))
    p.command(0.0, 0.5, 0.5)
    p.advance(1.0)
    assert p.pose.x == pytest.approx(0.05, abs=1e-3)  # 0.1 s of motion, then stopped
    assert p.wl == 0.0 and p.wr == 0.0


def test_each_wheel_holds_its_last_command_and_has_its_own_watchdog() -> None:
    """A drive with one command message per wheel hears one wheel at a time: the other
    keeps turning at its last command (None), until its own watchdog stops it."""
    p = DiffPlant(diff_plant_params(ROBOT, watchdog_s=0.1))
    for k in range(10):  # the left wheel's message, then the right one's, every tick
        p.command(k * 0.02, 0.5, None)
        p.advance(k * 0.02 + 0.01)
        assert p.wl == 0.5 and (k == 0 or p.wr == 0.3)  # the right wheel holds its own
        p.command(k * 0.02 + 0.01, None, 0.3)
        p.advance(k * 0.02 + 0.02)
        assert p.wr == 0.3 and p.wl == 0.5  # and the left one its own
    for k in range(10, 20):  # now only the left wheel's messages come
        p.command(k * 0.02, 0.5, None)
        p.advance(k * 0.02 + 0.02)
    assert p.wl == 0.5 and p.wr == 0.0  # its watchdog: 0.1 s after its last command
    assert p.pose.theta < 0  # the right wheel slower, then stopped: a right turn


def test_latency_and_first_order_response() -> None:
    p = DiffPlant(
        diff_plant_params(ROBOT, latency_s=0.05, tau_s=0.1, max_wheel_accel_mps2=1.0, watchdog_s=10)
    )
    p.command(0.0, 1.0, 1.0)
    p.advance(0.049)
    assert p.wl == 0.0
    p.advance(0.1)
    assert 0.0 < p.wl <= 1.0 * (0.1 - 0.049) + 1e-9  # accel-limited after the latency
    p.advance(3.0)
    assert p.wl == pytest.approx(1.0, rel=1e-6)


def test_radius_error_is_systematic_and_invisible_to_the_counts() -> None:
    p = DiffPlant(diff_plant_params(ROBOT, radius_error_left=0.02, watchdog_s=100))
    p.command(0.0, 0.5, 0.5)
    p.advance(2.0)
    cl, cr = p.raw_counts()
    assert abs(cl - cr) <= 1  # the encoders see a straight line
    assert p.pose.theta < -0.01  # the left wheel is larger: the robot veers right


def test_counters_wrap_at_the_signal_width() -> None:
    p = DiffPlant(diff_plant_params(ROBOT, counter_start=2**31 - 100, watchdog_s=100))
    a0, _ = p.raw_counts()
    p.command(0.0, 0.5, 0.5)
    p.advance(0.1)
    a1, _ = p.raw_counts()
    assert a1 < 0 < a0 and wrap_increment(a1, a0, 32) == pytest.approx(500, abs=1)


def test_drops_and_jitter() -> None:
    p = DiffPlant(diff_plant_params(ROBOT, drop_prob=0.2, jitter_s=0.002, seed=5))
    stamps = []
    t = 0.0
    for _ in range(1000):
        t = p.next_feedback_t
        p.advance(t)
        fb = p.feedback_due()
        if fb is not None:
            stamps.append(fb[0] - t)
    assert p.dropped_frames + p.sent_frames == 1000
    assert 150 < p.dropped_frames < 250
    assert max(abs(s) for s in stamps) <= 0.002 and max(stamps) > 0.001


def test_articulated_circle_and_joint_rate_term() -> None:
    pp = articulated_plant_params(ART_ROBOT, watchdog_s=1e9, step_s=0.0005)
    p = ArticulatedPlant(pp, pose=Pose(0.0, 0.0, 0.0), phi=0.3)
    p.command(0.0, 1.0, 0.3)
    rf = front_radius(0.3, 1.5, 2.0)
    t_loop = 2 * math.pi * rf / 1.0
    p.advance(t_loop)
    assert math.hypot(p.pose.x, p.pose.y) < 1e-3
    # turning the joint at standstill turns the front body by b·Δφ/(a·cos φ + b)
    q = ArticulatedPlant(
        articulated_plant_params(ART_ROBOT, watchdog_s=1e9, step_s=0.0005, max_joint_rate_radps=0.5)
    )
    q.command(0.0, 0.0, 0.2)
    q.advance(1.0)
    assert q.phi == pytest.approx(0.2)
    # θ = ∫ b dφ / (a cos φ + b)
    n = 20000
    th = sum(2.0 * (0.2 / n) / (1.5 * math.cos((k + 0.5) * 0.2 / n) + 2.0) for k in range(n))
    assert q.pose.theta == pytest.approx(th, rel=1e-4)
    assert (q.pose.x, q.pose.y) == (0.0, 0.0)


def test_articulated_hold_and_rate_limit() -> None:
    p = ArticulatedPlant(
        articulated_plant_params(ART_ROBOT, max_joint_rate_radps=0.5, watchdog_s=1e9)
    )
    p.command(0.0, 0.0, 0.4)
    p.advance(0.4)
    assert p.phi == pytest.approx(0.2, abs=1e-9)  # rate-limited
    p.command(0.4, 0.0, None)  # HOLD
    p.advance(1.0)
    assert p.phi == pytest.approx(0.2, abs=1e-9)
    assert p.measured()[1] == pytest.approx(0.2, abs=1e-4)


def test_a_plant_starved_of_cpu_says_how_far_behind_each_schedule_it_is() -> None:
    """Two feedback messages (100 ms speed, 20 ms joint), polled once 1 s late: the
    speed is sent first, and each schedule counts the frames due and not yet sent."""
    pp = articulated_plant_params(
        ART_ROBOT, feedback_period_s=0.1, joint_feedback_period_s=0.02, watchdog_s=1e9
    )
    p = ArticulatedPlant(pp, pose=Pose(0.0, 0.0, 0.0))
    speed, joint = p.schedules
    assert (speed.period_s, joint.period_s) == (0.1, 0.02)
    assert (speed.behind(0.0), joint.behind(0.0)) == (0, 0)
    p.advance(1.0)
    assert (speed.behind(1.0), joint.behind(1.0)) == (10, 50)  # 0.1 … 1.0, 0.02 … 1.0
    for _ in range(12):  # the speed's 10 first, then the joint's
        assert p.feedback_due() is not None
    assert (speed.behind(1.0), joint.behind(1.0)) == (0, 48)
    (one,) = DiffPlant(diff_plant_params(ROBOT)).schedules  # one message, one schedule
    assert one.behind(0.0) == 0
