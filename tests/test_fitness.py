"""The directed-locomotion fitness (paper section 3.4, equations 5-9; reference README section 6) and trajectories.

F = |D| / (L + eps) * (D / (delta + 1) - P), omega = 0.01, eps = 1e-10, angles in radians; the target is
relative to the start heading, positive counter-clockwise; L sums the 10 segments between the 11 positions
sampled at every 10 % of the trial.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from robotctl.core.fitness import EPSILON, OMEGA, directed_fitness, score
from robotctl.core.trajectory import (
    Trajectory,
    TrajectoryError,
    parse_trajectory_csv,
    read_trajectory_csv,
)

SQ2 = math.sqrt(2)


def line(x1: float, y1: float, duration: float = 60.0, yaw=None) -> Trajectory:
    """A straight, uniform run from (0, 0) to (x1, y1)."""
    return Trajectory([0.0, duration], [0.0, x1], [0.0, y1], yaw)


def positive_zero(value: float) -> bool:
    return value == 0.0 and math.copysign(1.0, value) == 1.0


def test_constants_are_the_papers():
    assert OMEGA == 0.01
    assert 0 < EPSILON <= 1e-6


# --- hand-computed cases -----------------------------------------------------------------------------------------


def test_straight_along_the_target():
    # 1 m along +x in 60 s, heading 0, direction 0:
    #   beta1 = 0, delta = 0, D = +1, P = 0.01 * 0 = 0, L = 1
    #   F = |1| / (1 + 1e-10) * (1 / (0 + 1) - 0) = 0.9999999999
    s = score(line(1.0, 0.0), direction_deg=0.0)
    assert s.fitness == pytest.approx(1.0 / (1.0 + EPSILON), rel=1e-12)
    assert s.fitness == pytest.approx(1.0, abs=1e-9)
    assert s.speed_m_per_min == pytest.approx(1.0)  # D / 60 s * 60
    assert s.deviation_deg == pytest.approx(0.0, abs=1e-12)
    assert s.distance_m == pytest.approx(1.0)
    assert s.penalty == pytest.approx(0.0, abs=1e-15)
    assert s.path_length_m == pytest.approx(1.0)
    assert s.displacement_m == pytest.approx(1.0)
    assert s.duration_s == 60.0
    assert s.heading_deg == 0.0 and s.direction_deg == 0.0


def test_speed_is_per_minute():
    # 1 m in 30 s: D = 1, speed = 1 / 30 * 60 = 2 m/min; F does not depend on time: still ~1
    s = score(line(1.0, 0.0, duration=30.0), 0.0)
    assert s.speed_m_per_min == pytest.approx(2.0)
    assert s.fitness == pytest.approx(1.0, abs=1e-9)


def test_target_is_relative_to_the_start_heading():
    # heading 90 deg (facing +y), direction -90 deg (to its right): the absolute target is 0 rad, the +x axis.
    # Moving 1 m along +x is then exactly the straight case: F ~ 1.0, deviation 0, speed 1 m/min
    s = score(line(1.0, 0.0), direction_deg=-90.0, heading_rad=math.pi / 2)
    assert s.fitness == pytest.approx(1.0, abs=1e-9)
    assert s.deviation_deg == pytest.approx(0.0, abs=1e-9)
    assert s.speed_m_per_min == pytest.approx(1.0)
    assert s.penalty == pytest.approx(0.0, abs=1e-12)
    assert s.heading_deg == pytest.approx(90.0)
    assert s.direction_deg == -90.0
    # while direction 0 with that heading asks for +y: the same run is now perpendicular
    s = score(line(1.0, 0.0), direction_deg=0.0, heading_rad=math.pi / 2)
    assert s.deviation_deg == pytest.approx(90.0)
    assert s.fitness == pytest.approx(0.0, abs=1e-12)


def test_perpendicular_motion():
    # 1 m along +x, target +90 deg (+y): beta1 = 0, delta = pi/2 -> sign = -1, |p - p0| = 0 -> D = 0;
    # P = 0.01 * 1 = 0.01; F = |0| / 1 * (...) = 0
    s = score(line(1.0, 0.0), direction_deg=90.0)
    assert s.fitness == pytest.approx(0.0, abs=1e-12)
    assert s.deviation_deg == pytest.approx(90.0)
    assert s.distance_m == pytest.approx(0.0, abs=1e-12)
    assert s.penalty == pytest.approx(0.01)
    assert s.speed_m_per_min == pytest.approx(0.0, abs=1e-12)
    # exactly perpendicular in floating point (1 m along +y, target 0): F is exactly +0.0
    s = score(line(0.0, 1.0), direction_deg=0.0)
    assert s.deviation_deg == 90.0
    assert s.penalty == pytest.approx(0.01)
    assert positive_zero(s.fitness)


def test_backwards():
    # 1 m along -x, target 0: beta1 = pi, delta = pi >= pi/2 -> D = -1; p1 is on the target line -> P = 0; L = 1
    #   F = |-1| / 1 * (-1 / (pi + 1) - 0) = -0.241453007...
    s = score(line(-1.0, 0.0), direction_deg=0.0)
    assert s.fitness == pytest.approx(-1.0 / (math.pi + 1.0), rel=1e-9)
    assert s.fitness == pytest.approx(-0.24145300700522387, rel=1e-9)
    assert s.distance_m == pytest.approx(-1.0)
    assert s.deviation_deg == pytest.approx(180.0)
    assert s.speed_m_per_min == pytest.approx(-1.0)
    assert s.penalty == pytest.approx(0.0, abs=1e-15)


def test_forty_five_degrees_off():
    # straight to (1, 1), target 0: beta1 = pi/4 = delta; D = projection on +x = 1; P = 0.01 * |p1 - p| = 0.01 * 1;
    # L = sqrt2.  F = 1 / sqrt2 * (1 / (1 + pi/4) - 0.01) = 0.70711 * (0.56010 - 0.01) = 0.388978841...
    s = score(line(1.0, 1.0), direction_deg=0.0)
    assert s.deviation_deg == pytest.approx(45.0)
    assert s.distance_m == pytest.approx(1.0)
    assert s.penalty == pytest.approx(0.01)
    assert s.path_length_m == pytest.approx(SQ2)
    assert s.displacement_m == pytest.approx(SQ2)
    assert s.fitness == pytest.approx(1 / SQ2 * (1 / (1 + math.pi / 4) - 0.01), rel=1e-9)
    assert s.fitness == pytest.approx(0.3889788417454968, rel=1e-9)
    # the mirror image (target -45 deg... i.e. 45 deg to the other side) scores the same
    mirror = score(line(1.0, -1.0), direction_deg=0.0)
    assert mirror.fitness == pytest.approx(s.fitness, rel=1e-12)


def test_penalty_grows_with_the_distance_from_the_target_line():
    # end at (2, 2) vs (1, 1): delta is the same 45 deg, D and P double, L doubles:
    #   F = 2 / (2 sqrt2) * (2 / (1 + pi/4) - 0.02) = 2 * F(1, 1) exactly
    small, big = score(line(1.0, 1.0), 0.0), score(line(2.0, 2.0), 0.0)
    assert big.penalty == pytest.approx(0.02)
    assert big.fitness == pytest.approx(2 * small.fitness, rel=1e-9)


def test_curved_path_scores_lower_than_straight():
    # same end point (1, 0), but via (0.5, 0.5) at half time: samples at 0, 6, ..., 60 s lie on the two legs,
    # so L = 2 * sqrt(0.5^2 + 0.5^2) = sqrt2; D = 1, delta = 0, P = 0 -> F = 1 / sqrt2 * 1 = 0.7071 < 1
    curved = score(Trajectory([0, 30, 60], [0, 0.5, 1.0], [0, 0.5, 0.0]), 0.0)
    straight = score(line(1.0, 0.0), 0.0)
    assert curved.path_length_m == pytest.approx(SQ2)
    assert curved.displacement_m == pytest.approx(1.0)
    assert curved.distance_m == pytest.approx(1.0)
    assert curved.deviation_deg == pytest.approx(0.0, abs=1e-12)
    assert curved.fitness == pytest.approx(1 / SQ2, rel=1e-9)
    assert curved.fitness < straight.fitness


def test_positive_angles_are_counter_clockwise():
    # 1 m along +y with heading 0 (a run to the robot's left... of the +x axis, i.e. counter-clockwise)
    # direction +40: delta = 50 deg = 0.872665 rad, D = sin 40 = 0.642788, P = 0.01 cos 40 = 0.0076604, L = 1
    #   F = 0.642788 * (0.642788 / 1.872665 - 0.0076604) = 0.215711...
    # direction -40: delta = 130 deg = 2.268928 rad -> D = -0.642788, same P
    #   F = 0.642788 * (-0.642788 / 3.268928 - 0.0076604) = -0.131319...
    left = score(line(0.0, 1.0), direction_deg=40.0)
    right = score(line(0.0, 1.0), direction_deg=-40.0)
    assert left.deviation_deg == pytest.approx(50.0)
    assert right.deviation_deg == pytest.approx(130.0)
    assert left.fitness == pytest.approx(0.21571125568683527, rel=1e-9)
    assert right.fitness == pytest.approx(-0.13131896324151524, rel=1e-9)
    assert left.distance_m == pytest.approx(math.sin(math.radians(40)))
    assert right.distance_m == pytest.approx(-math.sin(math.radians(40)))
    assert left.penalty == pytest.approx(0.01 * math.cos(math.radians(40)))
    assert left.fitness > right.fitness


def test_deviation_wraps_around_pi():
    # heading 170 deg, direction +20 deg: absolute target 190 deg = -170 deg. Moving 1 m toward -170 deg is
    # exactly on target: beta1 = -170 deg, |beta1 - beta0| = 360 deg -> delta = 0 (equation 5), F ~ 1
    a = math.radians(-170)
    s = score(line(math.cos(a), math.sin(a)), direction_deg=20.0, heading_rad=math.radians(170))
    assert s.deviation_deg == pytest.approx(0.0, abs=1e-9)
    assert s.fitness == pytest.approx(1.0, abs=1e-9)
    # and 20 deg past the target, across the +-180 line: delta = 20 deg, never 340
    b = math.radians(170)
    s = score(line(math.cos(b), math.sin(b)), direction_deg=20.0, heading_rad=math.radians(170))
    assert s.deviation_deg == pytest.approx(20.0)


def test_directed_fitness_returns_the_terms():
    # the 45 deg case through the function itself: (F, delta, D, P, L)
    points = np.array([[0.0, 0.0], [0.5, 0.5], [1.0, 1.0]])
    f, delta, d, p, length = directed_fitness(points, 0.0)
    assert delta == pytest.approx(math.pi / 4)
    assert d == pytest.approx(1.0)
    assert p == pytest.approx(0.01)
    assert length == pytest.approx(SQ2)
    assert f == pytest.approx(0.3889788417454968, rel=1e-9)
    # omega is a parameter: with omega = 0.1, P = 0.1 and F = 1/sqrt2 * (0.560099 - 0.1)
    f, _, _, p, _ = directed_fitness(points, 0.0, omega=0.1)
    assert p == pytest.approx(0.1)
    assert f == pytest.approx(1 / SQ2 * (1 / (1 + math.pi / 4) - 0.1), rel=1e-9)


# --- sampling: 11 points at every 10 % of the trial, interpolated -------------------------------------------------


def test_samples_at_every_ten_percent_interpolated_from_irregular_times():
    # recorded at t = 100, 115, 160 (irregular), from (0, 0) to (3, 0) to (3, 9). Duration 60 s, so the samples
    # are at 100, 106, ..., 160: (0,0) (1.2,0) (2.4,0) (3,0.6) (3,1.8) (3,3) (3,4.2) (3,5.4) (3,6.6) (3,7.8) (3,9)
    # (at 118 s: 3/45 of the second leg -> y = 0.6). The sample polyline cuts the corner:
    #   L = 2.4 + sqrt(0.6^2 + 0.6^2) + 8.4 = 11.648528  (the recorded path is 12)
    # End (3, 9), target 0: delta = atan2(9, 3) = 1.2490458, D = 3, P = 0.01 * 9 = 0.09
    #   F = 3 / 11.648528 * (3 / 2.2490458 - 0.09) = 0.3203578...
    traj = Trajectory([100.0, 115.0, 160.0], [0.0, 3.0, 3.0], [0.0, 0.0, 9.0])
    s = score(traj, 0.0)
    expected = [
        [100, 0, 0], [106, 1.2, 0], [112, 2.4, 0], [118, 3, 0.6], [124, 3, 1.8], [130, 3, 3.0],
        [136, 3, 4.2], [142, 3, 5.4], [148, 3, 6.6], [154, 3, 7.8], [160, 3, 9.0],
    ]  # fmt: skip
    assert len(s.samples) == 11
    np.testing.assert_allclose(np.array(s.samples), np.array(expected, dtype=float), rtol=0, atol=1e-9)
    assert s.path_length_m == pytest.approx(2.4 + math.sqrt(0.72) + 8.4)
    assert s.path_length_m == pytest.approx(11.648528137423858)
    assert s.displacement_m == pytest.approx(math.sqrt(90))
    assert s.duration_s == pytest.approx(60.0)
    assert s.penalty == pytest.approx(0.09)
    assert s.distance_m == pytest.approx(3.0)
    assert s.fitness == pytest.approx(0.3203578237827928, rel=1e-9)
    assert s.speed_m_per_min == pytest.approx(3.0)


def test_path_length_only_sees_the_sampled_positions():
    # a 5 m excursion to (0, 5) at t = 3 s falls between the samples at 0 and 6 s, which are (0, 0) and (0.6, 0):
    # the 11 positions lie on the x axis, L = 6 m = displacement, F = 6 / 6 * (6 / 1 - 0) = 6
    traj = Trajectory([0, 3, 6, 60], [0, 0, 0.6, 6.0], [0, 5, 0, 0])
    s = score(traj, 0.0)
    assert s.path_length_m == pytest.approx(6.0)
    assert s.fitness == pytest.approx(6.0, rel=1e-9)
    assert [p[0] for p in s.samples] == pytest.approx([6.0 * k for k in range(11)])


def test_many_recorded_points_give_the_same_samples():
    # a densely recorded straight run and its two-point version give identical samples and scores
    t = np.linspace(0, 60, 601)
    dense = Trajectory(t, t / 60 * 2.0, t / 60 * 0.5)
    sparse = line(2.0, 0.5)
    a, b = score(dense, 10.0), score(sparse, 10.0)
    np.testing.assert_allclose(np.array(a.samples), np.array(b.samples), atol=1e-12)
    assert a.fitness == pytest.approx(b.fitness, rel=1e-12)


def test_zero_duration_is_refused():
    with pytest.raises(ValueError):
        score(Trajectory([5.0, 5.0], [0.0, 1.0], [0.0, 0.0]), 0.0)


# --- heading: yaw[0], or heading_rad --------------------------------------------------------------------------------


def test_score_uses_the_first_yaw_as_heading():
    # yaw starts at 90 deg (later values do not matter); direction -90 -> absolute target 0 -> +x run scores ~1
    traj = Trajectory([0, 30, 60], [0, 0.5, 1.0], [0, 0, 0], yaw=[math.pi / 2, 2.0, -1.0])
    s = score(traj, direction_deg=-90.0)
    assert s.heading_deg == pytest.approx(90.0)
    assert s.fitness == pytest.approx(1.0, abs=1e-9)
    # without yaw the heading is 0: direction -90 is -y, the +x run is perpendicular
    no_yaw = score(Trajectory(traj.t, traj.x, traj.y), direction_deg=-90.0)
    assert no_yaw.heading_deg == 0.0
    assert no_yaw.fitness == pytest.approx(0.0, abs=1e-12)
    assert no_yaw.deviation_deg == pytest.approx(90.0)


def test_heading_rad_overrides_yaw():
    traj = Trajectory([0, 60], [0, 1.0], [0, 0], yaw=[math.pi / 2, math.pi / 2])
    s = score(traj, direction_deg=-90.0, heading_rad=0.0)
    assert s.heading_deg == 0.0
    assert s.deviation_deg == pytest.approx(90.0)
    assert s.fitness == pytest.approx(0.0, abs=1e-12)
    s = score(traj, direction_deg=0.0, heading_rad=0.0)
    assert s.fitness == pytest.approx(1.0, abs=1e-9)


# --- no negative zero ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("direction", [0.0, 90.0, -90.0, 135.0, 180.0, -180.0])
def test_standstill_fitness_is_positive_zero(direction):
    # no displacement: D = 0 (with the sign -1 when delta >= 90 deg), L = 0 -> F = 0, never -0.0
    s = score(Trajectory([0, 60], [0.3, 0.3], [-0.2, -0.2]), direction)
    assert positive_zero(s.fitness)
    f = directed_fitness(np.zeros((11, 2)), math.radians(direction))[0]
    assert positive_zero(f)


@pytest.mark.parametrize(
    "end,direction", [((1, 0), 90.0), ((1, 0), -90.0), ((0, 1), 0.0), ((0, 1), 180.0), ((0, -1), 0.0)]
)
def test_exactly_perpendicular_fitness_is_not_negative_zero(end, direction):
    # delta = 90 deg: D = copysign(|along|, -1) with along 0 or ~1e-16, P = 0.01 -> F = |D| * (D/(delta+1) - P),
    # which is -0.0 (or -1e-18) before equation 9's "+ 0.0"; a zero must come out as +0.0
    s = score(line(*end), direction)
    assert s.deviation_deg == pytest.approx(90.0)
    assert abs(s.fitness) < 1e-12
    assert not (s.fitness == 0.0 and math.copysign(1.0, s.fitness) < 0)
    f = directed_fitness(np.array([[0.0, 0.0], list(end)], dtype=float), math.radians(direction))[0]
    assert not (f == 0.0 and math.copysign(1.0, f) < 0)


@pytest.mark.parametrize("direction", [90.0, 180.0, -135.0])
def test_standstill_metrics_are_not_negative_zero(direction):
    # the interpretable metrics of a robot that did not move: 0 m and 0 m/min, not "-0.00 m/min"
    s = score(Trajectory([0, 60], [0, 0], [0, 0]), direction)
    assert positive_zero(s.distance_m), s.distance_m
    assert positive_zero(s.speed_m_per_min), s.speed_m_per_min


# --- metrics --------------------------------------------------------------------------------------------------------


def test_metrics_and_to_dict():
    # out 3 m along +x and 1 m back in 40 s, recorded at t = 10, 40, 50 (samples every 4 s from 10 to 50):
    # samples x = 0, 0.4, 0.8, ..., 2.8 (t = 38), then t = 42 -> 2.8 (the corner is at 40 s, between 38 and 42)
    traj = Trajectory([10.0, 40.0, 50.0], [0.0, 3.0, 2.0], [0.0, 0.0, 0.0])
    s = score(traj, 0.0)
    assert s.duration_s == pytest.approx(40.0)
    assert s.displacement_m == pytest.approx(2.0)
    # samples: 0, .4, .8, 1.2, 1.6, 2.0, 2.4, 2.8 (t=38), 2.8 (t=42: 3 - 0.2), 2.4 (t=46), 2.0 (t=50)
    #   L = 2.8 + 0 + 0.4 + 0.4 = 3.6
    assert s.path_length_m == pytest.approx(3.6)
    assert s.speed_m_per_min == pytest.approx(2.0 / 40.0 * 60.0)
    # F = 2 / 3.6 * 2 = 1.1111
    assert s.fitness == pytest.approx(2.0 / 3.6 * 2.0, rel=1e-9)
    d = s.to_dict()
    assert d["path_length_m"] == s.path_length_m and d["displacement_m"] == s.displacement_m
    assert d["duration_s"] == s.duration_s and d["fitness"] == s.fitness
    assert len(d["samples"]) == 11


# --- trajectory CSV ------------------------------------------------------------------------------------------------


def test_csv_round_trip_with_yaw():
    traj = Trajectory(
        [0.0, 0.5, 1.25, 60.0], [0.0, 0.123456, -1.5, 2.0], [0.0, 1e-6, 3.25, -0.75], yaw=[0.1, 0.2, -3.0, 3.1]
    )
    text = traj.to_csv()
    assert text.splitlines()[0] == "t,x,y,yaw"
    back = parse_trajectory_csv(text)
    for name in ("t", "x", "y", "yaw"):
        np.testing.assert_allclose(getattr(back, name), getattr(traj, name), rtol=0, atol=5e-7)
    assert len(back) == 4


def test_csv_round_trip_without_yaw(tmp_path):
    traj = line(1.5, -0.25)
    path = tmp_path / "run.csv"
    traj.save_csv(path)
    back = read_trajectory_csv(path)
    assert back.yaw is None
    assert path.read_text().splitlines()[0] == "t,x,y"
    np.testing.assert_allclose(back.x, traj.x)
    np.testing.assert_allclose(back.y, traj.y)
    np.testing.assert_allclose(back.t, traj.t)
    assert score(back, 0.0).fitness == pytest.approx(score(traj, 0.0).fitness)


def test_csv_columns_in_any_order_and_spaces():
    back = parse_trajectory_csv(" y , t ,x\n0,0,0\n2,10,1\n")
    assert back.t.tolist() == [0.0, 10.0] and back.x.tolist() == [0.0, 1.0] and back.y.tolist() == [0.0, 2.0]


def bad_csv(text: str, *fragments: str) -> str:
    with pytest.raises(TrajectoryError) as info:
        parse_trajectory_csv(text, source="run.csv")
    message = str(info.value)
    assert "run.csv" in message
    for fragment in fragments:
        assert fragment in message, message
    return message


def test_csv_non_numeric_cell():
    bad_csv("t,x,y\n0,0,0\n1,abc,0\n2,0,0\n", "line 3", "column 'x'", "'abc'")


def test_csv_non_numeric_yaw():
    bad_csv("t,x,y,yaw\n0,0,0,0\n1,0,0,north\n", "line 3", "column 'yaw'")


def test_csv_short_row():
    bad_csv("t,x,y\n0,0,0\n1,0\n", "line 3", "column 'y'")


@pytest.mark.parametrize("header,missing", [("t,x", "y"), ("t,y", "x"), ("time,x,y", "t"), ("", "t, x, y")])
def test_csv_missing_column(header, missing):
    bad_csv(f"{header}\n0,0\n1,1\n", f"column(s) {missing}")


@pytest.mark.parametrize("text,found", [("t,x,y\n", 0), ("t,x,y\n0,0,0\n", 1), ("t,x,y\n0,0,0\n\n\n", 1)])
def test_csv_fewer_than_two_rows(text, found):
    bad_csv(text, "at least two rows", f"found {found}")


@pytest.mark.parametrize(
    "text,line_no",
    [
        ("t,x,y\n0,0,0\n1,0,0\n1,0,0\n", 4),  # repeated time on line 4
        ("t,x,y\n0,0,0\n2,0,0\n1,0,0\n3,0,0\n", 4),  # going back on line 4
        ("t,x,y\n0,0,0\n1,0,0\n2,0,0\n3,0,0\n2.5,0,0\n", 6),
    ],
)
def test_csv_time_not_increasing(text, line_no):
    bad_csv(text, f"line {line_no}", "column 't'", "increase")


def test_csv_time_not_increasing_after_a_blank_line_names_the_right_line():
    # blank lines are skipped; the offending row is still the file's line 5
    text = "t,x,y\n0,0,0\n\n1,0,0\n1,0,0\n"
    bad_csv(text, "line 5", "column 't'")


@pytest.mark.parametrize("cell", ["nan", "NaN", "inf", "-Infinity"])
def test_csv_non_finite(cell):
    bad_csv(f"t,x,y\n0,0,0\n1,0,{cell}\n", "line 3", "column 'y'", "not finite")


def test_csv_missing_file(tmp_path):
    with pytest.raises(TrajectoryError, match="missing.csv"):
        read_trajectory_csv(tmp_path / "missing.csv")
