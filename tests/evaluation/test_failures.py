import pytest

from spacedex.errors import InputError
from spacedex.evaluation.failures import FAILURE_CLASSES, classify

LIFT = 0.04


def result(**kw):
    base = {
        "success": False,
        "plan": {"type": "plan"},
        "error": None,
        "robot_failure": "timeout",
        "subtasks": [
            {
                "kind": "grasp",
                "outcome": "failed",
                "steps": 50,
                "max_lift": 0.0,
                "tactile_saturated_steps": 0,
            }
        ],
    }
    base.update(kw)
    return base


def grasp(**kw):
    g = {
        "kind": "grasp",
        "outcome": "failed",
        "steps": 50,
        "max_lift": 0.0,
        "tactile_saturated_steps": 0,
    }
    g.update(kw)
    return g


@pytest.mark.parametrize(
    ("kw", "expected"),
    [
        ({"success": True}, None),
        (
            {"plan": {"type": "target_not_visible"}, "robot_failure": None, "subtasks": []},
            "planner_no_view",
        ),
        (
            {"plan": {"type": "error"}, "error": "planner error: ...", "subtasks": []},
            "planner_no_view",
        ),
        ({"robot_failure": "shelf_collision"}, "shelf_collision"),
        ({"robot_failure": "deformable_crushed"}, "deformable_crushed"),
        ({"robot_failure": "slip_or_drop"}, "slip_or_drop"),
        ({"robot_failure": "knocked_off"}, "knocked_off"),
        ({"robot_failure": "instability"}, "instability"),
        ({"robot_failure": None, "subtasks": [grasp(outcome="mask_lost", steps=0)]}, "mask_lost"),
        ({"subtasks": [grasp(tactile_saturated_steps=3)]}, "tactile_saturation"),
        ({"subtasks": [grasp()]}, "no_grasp"),
        ({"robot_failure": None, "subtasks": [grasp(outcome="policy_error", steps=0)]}, "no_grasp"),
        ({"subtasks": [grasp(max_lift=0.05)]}, "timeout"),  # lifted, not held long enough
        ({"subtasks": [grasp(max_lift=0.05, tactile_saturated_steps=9)]}, "timeout"),
        (
            {
                "subtasks": [
                    {"kind": "remove", "outcome": "failed", "steps": 300},
                    grasp(outcome="skipped", steps=0),
                ]
            },
            "timeout",  # the blockers used the whole budget
        ),
    ],
)
def test_classification_mapping(kw, expected):
    assert classify(result(**kw), LIFT) == expected


def test_terminal_failure_wins_over_saturation():
    r = result(robot_failure="shelf_collision", subtasks=[grasp(tactile_saturated_steps=5)])
    assert classify(r, LIFT) == "shelf_collision"


def test_every_class_is_defined_and_unknown_failure_rejected():
    for name, (label, definition) in FAILURE_CLASSES.items():
        assert name and label and definition
    with pytest.raises(InputError, match="unknown simulator failure 'exploded'"):
        classify(result(robot_failure="exploded"), LIFT)
