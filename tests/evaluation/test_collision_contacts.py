"""The report's tally of what touched in shelf-collision trials."""

from spacedex.evaluation.report import (
    collision_contacts,
    collision_places,
    robot_part,
    shelf_place,
)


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


def test_shelf_parts_are_named_relative_to_the_targets_layer() -> None:
    assert shelf_place("lip2", 2) == "own lip" and shelf_place("lip3", 2) == "another lip"
    assert shelf_place("board2", 2) == "own board" and shelf_place("board3", 2) == "ceiling"
    assert shelf_place("top", 3) == "ceiling" and shelf_place("top", 1) == "another board"
    assert shelf_place("board1", 3) == "another board"
    assert shelf_place("divider1", 1) == shelf_place("wall_left", 3) == "wall or divider"
    assert shelf_place("back", 1) == shelf_place("leg_fl", 2) == "back or leg"


def test_collision_places_tally_by_place_and_robot_part() -> None:
    records = [
        {"layer": 1, "collision_contact": ["index_3", "lip1"]},
        {"layer": 2, "collision_contact": ["arm_link6", "lip2"]},
        {"layer": 3, "collision_contact": ["hand", "top"]},
        {"layer": 2, "collision_contact": ["little_3", "board3"]},
        {"layer": 1, "collision_contact": None},
    ]
    places = collision_places(records)
    assert places["own lip"] == {"fingers": 1, "palm": 0, "arm": 1}
    assert places["ceiling"] == {"fingers": 1, "palm": 1, "arm": 0}
    assert sum(sum(c.values()) for c in places.values()) == 4
    from spacedex.evaluation.report import collision_place_table

    table = collision_place_table({"run": places})
    assert "| own lip | 1 | 0 | 1 | 2 |" in table and "| ceiling | 1 | 1 | 0 | 2 |" in table
    assert table[-1] == "| all | 2 | 1 | 1 | 4 |"
    assert not any("another board" in line for line in table)  # empty places are left out
    assert collision_place_table({"run": {}}) == []  # a summary written before the field existed
