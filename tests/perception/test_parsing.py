import re

import pytest

from spacedex.perception.parsing import extract_json, parse_reply

SENT = (100, 50)  # w, h of the image sent


def test_plain_json_ok():
    a = parse_reply(
        '{"target": "red can", "bbox_2d": [10, 5, 30, 25], "confidence": 0.8}', "front", SENT, SENT
    )
    assert (
        a.status == "ok" and a.box == (10, 5, 30, 25) and a.confidence == 0.8 and a.blockers == ()
    )


def test_fenced_json_with_trailing_text():
    text = 'Here you go:\n```json\n{"target": "red can", "visible": true, "bbox_2d": [1,2,3,4], "confidence": 0.7, "layer": 2}\n```\nLet me know!'
    a = parse_reply(text, "left", SENT, SENT)
    assert a.ok and a.layer == 2 and a.raw == text


def test_broken_json_is_repaired():
    text = "{'target': 'red can', 'bbox_2d': [1, 2, 3, 4,], 'confidence': 0.6, 'blocked_by': [{'object': 'box', 'relation': 'In front of'},]"
    a = parse_reply(text, "left", SENT, SENT)
    assert a.ok and a.confidence == 0.6
    assert a.blockers[0].name == "box" and a.blockers[0].relation == "in_front_of"


def test_single_element_list_is_unwrapped():
    a = parse_reply('[{"target": "can", "bbox_2d": [1,2,3,4], "confidence": 0.9}]', "f", SENT, SENT)
    assert a.ok


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("I see no can.", "no JSON object"),
        ('{"target": "can", "bbox_2d": [10, 5, 130, 25], "confidence": 0.8}', "outside the 100x50"),
        ('{"target": "can", "bbox_2d": [10, 5, 30, 51], "confidence": 0.8}', "outside"),
        ('{"target": "can", "bbox_2d": [30, 5, 10, 25], "confidence": 0.8}', "empty"),
        ('{"target": "can", "bbox_2d": [-1, 5, 10, 25], "confidence": 0.8}', "outside"),
        ('{"target": "can", "bbox_2d": [1, 5, 10], "confidence": 0.8}', r"\[x1, y1, x2, y2\]"),
        (
            '{"target": "can", "bbox_2d": [1, 5, 10, 25], "confidence": 1.3}',
            "confidence.*less than or equal to 1",
        ),
        ('{"target": "can", "bbox_2d": [1, 5, 10, 25], "confidence": -0.1}', "confidence"),
        ('{"target": "can", "bbox_2d": [1, 5, 10, 25]}', "confidence.*Field required"),
        ('{"target": "can", "bbox_2d": [1, 5, 10, 25], "confidence": "very"}', "confidence"),
        ('{"target": "can", "visible": true, "confidence": 0.9}', "bbox_2d None"),
        ('{"target": null, "confidence": 0.0, "reason": "nothing like that"}', "nothing like that"),
        (
            '{"target": "can", "bbox_2d": [1,2,3,4], "confidence": 0.5, "blocked_by": [{"object": "x", "relation": "behind"}]}',
            "relation 'behind'",
        ),
        ('["a", "b"]', "expected one JSON object"),
    ],
)
def test_bad_replies_are_failed_views_with_reasons(text, match):
    a = parse_reply(text, "right", SENT, SENT)
    assert a.status == "failed" and a.confidence is None and a.box is None
    assert a.reason and re.search(match, a.reason), a.reason
    assert a.raw == text


def test_not_visible_is_not_a_failure():
    a = parse_reply(
        '{"target": "can", "visible": false, "bbox_2d": null, "confidence": 0.0}', "r", SENT, SENT
    )
    assert a.status == "not_visible" and a.box is None and a.confidence == 0.0


def test_bbox_scaled_from_sent_to_original():
    # Sent 100x50, original 400x200: every coordinate scales by 4.
    text = '{"target": "can", "bbox_2d": [10, 5, 30, 25], "confidence": 0.8, "blocked_by": [{"object": "box", "relation": "beside", "bbox_2d": [0, 0, 100, 50]}]}'
    a = parse_reply(text, "front", (100, 50), (400, 200))
    assert a.box == (40.0, 20.0, 120.0, 100.0)
    assert a.blockers[0].box == (0.0, 0.0, 400.0, 200.0)
    # Anisotropic: 112 x 56 sent for 1280 x 720.
    b = parse_reply(
        '{"target": "can", "bbox_2d": [56, 28, 112, 56], "confidence": 0.8}',
        "f",
        (112, 56),
        (1280, 720),
    )
    assert b.box == pytest.approx((640.0, 360.0, 1280.0, 720.0))


def test_bad_blocker_box_is_dropped_with_warning():
    text = '{"target": "can", "bbox_2d": [1,2,3,4], "confidence": 0.8, "blocked_by": [{"object": "box", "relation": "beside", "bbox_2d": [0, 0, 999, 5]}]}'
    a = parse_reply(text, "f", SENT, SENT)
    assert a.ok and a.blockers[0].box is None and "dropped box" in a.warnings[0]


def test_blocks_naming_target_means_target():
    text = '{"target": "can", "bbox_2d": [1,2,3,4], "confidence": 0.8, "blocked_by": [{"object": "box", "relation": "beside", "blocks": "can"}, {"object": "cup", "relation": "on_top_of", "blocks": "box"}]}'
    a = parse_reply(text, "f", SENT, SENT)
    assert a.blockers[0].blocks is None and a.blockers[1].blocks == "box"


def test_extract_json_prefers_fence():
    assert extract_json('noise {"a": 1} ```json\n{"b": 2}\n```') == {"b": 2}
