"""The report's tally of what touched in shelf-collision trials."""

from spacedex.evaluation.report import collision_contacts, robot_part


def test_robot_bodies_group_into_arm_palm_and_fingers() -> None:
    assert robot_part("arm_link4") == "arm"
    assert robot_part("hand") == "palm"
    assert robot_part("index_3") == robot_part("thumb_0") == "fingers"


def test_collision_contacts_count_pairs_most_frequent_first() -> None:
    records = [
        {"collision_contact": ["index_3", "top"]},
        {"collision_contact": ["arm_link5", "board2"]},
        {"collision_contact": ["middle_2", "top"]},
        {"collision_contact": None},  # a trial that did not end in a shelf collision
        {},  # a record written before the field existed
    ]
    assert collision_contacts(records) == {"fingers / top": 2, "arm / board2": 1}
