"""The paper's corridor experiments. Fast checks by default; the full protocols are slow."""

import pytest

import tasks
from tasks import centring, frontal, moving_grating, obstacle, odometry, speed


def test_registry():
    assert tasks.list_tasks() == ["centring", "moving_grating", "obstacle", "speed", "odometry", "frontal"]
    assert tasks.get("speed") is speed
    with pytest.raises(ValueError, match="task name must be one of"):
        tasks.get("maze")


def test_centring_converges_to_the_midline():
    r = centring.run(pairs=("grating_vs_noise",), offsets=(-0.15, 0.15))
    assert r["max_final_offset_over_width"] < centring.REFERENCE["max_final_offset_over_width"]
    assert r["collisions"] == 0


def test_moving_grating_equilibrium():
    r = moving_grating.run(periods=(0.1,))
    assert r["max_relative_error"] < moving_grating.REFERENCE["max_relative_error"]
    assert not any(row["collided"] for row in r["rows"])


@pytest.mark.slow
def test_centring_all_texture_pairs():
    r = centring.run()
    assert r["max_final_offset_over_width"] < 0.02 and r["collisions"] == 0


@pytest.mark.slow
def test_moving_grating_periods_do_not_matter():
    r = moving_grating.run(periods=(0.05, 0.1))
    assert r["max_relative_error"] < 0.05


@pytest.mark.slow
def test_obstacle_gap_middle():
    r = obstacle.run()
    assert r["max_offset_over_gap"] < 0.10 and r["collisions"] == 0


@pytest.mark.slow
def test_speed_in_proportion_to_width():
    r = speed.run()
    assert r["r2"] >= 0.95 and r["slope_error"] < 0.05 and not r["collided"]


@pytest.mark.slow
def test_table1_distance2_more_consistent_off_centre():
    r = odometry.table1()
    for name in ("started off-centre", "off-centre, slower"):
        row = r["rows"][name]
        assert row["distance2"]["sd_pct"] < row["distance1"]["sd_pct"]


@pytest.mark.slow
def test_bee_tunnel_and_axial_stripes():
    r = odometry.bee_tunnel()
    for w in (0.07, 0.22):
        assert abs(r["ratio"][w] - r["width_ratio"][w]) < 0.05 * r["width_ratio"][w]
    assert r["stripes_fraction"] < 0.05 and not r["stripes_stopped"]


@pytest.mark.slow
def test_frontal_wall_stop():
    r = frontal.run()
    assert r["max_relative_error"] < 0.10
