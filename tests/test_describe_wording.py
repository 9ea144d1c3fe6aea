"""Exact sentence wording for every status, at and around the 0.5 m and 4.0 m thresholds."""

from __future__ import annotations

import pytest

from fastsmartway import DescriberConfig
from fastsmartway.describe import direction_label, spatial_sentence


@pytest.mark.parametrize(
    ("distance", "status", "sentence"),
    [
        (0.0, "very_close", "If you go forward, there is a very close obstacle."),
        (0.44, "very_close", "If you go forward, there is a very close obstacle."),
        (0.449, "very_close", "If you go forward, there is a very close obstacle."),
        (0.45, "very_close", "If you go forward, there is a very close obstacle."),
        (
            0.46,
            "very_close",
            "If you go forward, there is a very close obstacle.",
        ),  # the paper's rule
        (0.4999, "very_close", "If you go forward, there is a very close obstacle."),
        (0.5, "obstacle", "If you go forward, obstacle appears at 0.5 meters."),
        (2.345, "obstacle", "If you go forward, obstacle appears at 2.3 meters."),
        (3.94, "obstacle", "If you go forward, obstacle appears at 3.9 meters."),
        (3.96, "obstacle", "If you go forward, obstacle appears at 4.0 meters."),  # raw 3.96 < 4
        (4.0, "clear", "If you go forward, path is clear for moving forward in 4.0 meters."),
        (10.0, "clear", "If you go forward, path is clear for moving forward in 10.0 meters."),
        (None, "no_data", "If you go forward, no depth data is available."),
        (float("nan"), "no_data", "If you go forward, no depth data is available."),
    ],
)
def test_sentence_for_each_status_and_boundary(distance, status, sentence):
    """The status is the raw mean's against d_close = 0.5 and d_mid = 4 (the paper's rule), the
    number printed rounded: 0.46 is very close, 3.96 an obstacle "at 4.0 meters"."""
    assert spatial_sentence("go forward", distance) == (status, sentence)


def test_decimals_and_thresholds_come_from_the_config():
    """Two decimals and a 1 m close threshold change the wording accordingly."""
    config = DescriberConfig(close_m=1.0, mid_m=2.0, decimals=2)
    assert spatial_sentence("turn left 30 degrees", 0.994, config) == (
        "very_close",
        "If you turn left 30 degrees, there is a very close obstacle.",
    )
    assert spatial_sentence("turn left 30 degrees", 1.234, config) == (
        "obstacle",
        "If you turn left 30 degrees, obstacle appears at 1.23 meters.",
    )
    assert spatial_sentence("turn left 30 degrees", 2.0, config)[0] == "clear"


@pytest.mark.parametrize(
    ("yaw", "label"),
    [
        (0.0, "go forward"),
        (360.0, "go forward"),
        (30.0, "turn left 30 degrees"),
        (-30.0, "turn right 30 degrees"),
        (330.0, "turn right 30 degrees"),
        (90.0, "turn left 90 degrees"),
        (150.0, "turn left 150 degrees"),
        (180.0, "turn around"),
        (-180.0, "turn around"),
        (210.0, "turn right 150 degrees"),
        (270.0, "turn right 90 degrees"),
        (45.5, "turn left 45.5 degrees"),
        (-0.01, "go forward"),
    ],
)
def test_direction_labels_follow_the_yaw(yaw, label):
    """Yaw is CCW positive and taken modulo 360; (0, 180) is left, (180, 360) is right."""
    assert direction_label(yaw) == label
