"""Rollout gradients against central finite differences over a sweep of a parameter."""

import pytest

import tasks
from diffnav import gradcheck


def test_centring_gain_sweep_matches_finite_differences():
    """The centring task's batch loss (4 robots, 60 steps), gains 0.2 to 2 (the default):
    within 5 %. (Measured with the ring's acceptance of 2 units and Hann windows of 40 deg; with the
    former 1-unit acceptance and box windows the gradient was off by 178 % at 1.5, 2e5 at
    2 and 5e12 at 4: aliased ring detail and the windows' edges made the image-speed
    estimate wiggle with the robot's rotation, and the centring law's rate term amplified
    the wiggle.) Gains 2.5 to 4 are within 25 %, beyond the loss is flat (see the note)."""
    pts = gradcheck.sweep(tasks.get("centring"), "centring.gain", [0.2, 0.5, 1.0, 1.5, 2.0], robots=4, horizon=60)
    for p in pts:
        assert p.error < 0.05, p


def test_sweep_refuses_values_outside_the_range():
    with pytest.raises(ValueError, match=r"centring.gain = 25.0 is outside its range \[0, 20\]"):
        gradcheck.sweep(tasks.get("centring"), "centring.gain", [25.0], robots=2, horizon=4)
    with pytest.raises(ValueError, match="unknown parameter 'centring.gian'"):
        gradcheck.sweep(tasks.get("centring"), "centring.gian", [1.0], robots=2, horizon=4)
