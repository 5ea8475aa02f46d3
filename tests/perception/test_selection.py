from spacedex.perception import ViewAnswer, select_view
from spacedex.perception.selection import describe


def ok(view, c):
    return ViewAnswer(view=view, status="ok", target="can", box=(0, 0, 1, 1), confidence=c)


def test_argmax_over_threshold():
    a = {"left": ok("left", 0.6), "front": ok("front", 0.9), "right": ok("right", 0.7)}
    assert select_view(a, 0.5) == "front"


def test_threshold_is_strict():
    a = {"left": ok("left", 0.5), "front": ok("front", 0.5)}
    assert select_view(a, 0.5) is None
    a["right"] = ok("right", 0.5000001)
    assert select_view(a, 0.5) == "right"


def test_failed_and_not_visible_never_win():
    a = {
        "left": ViewAnswer.failed("left", "timeout"),
        "front": ViewAnswer(view="front", status="not_visible", target="can", confidence=0.99),
        "right": ok("right", 0.51),
    }
    assert select_view(a, 0.5) == "right"
    del a["right"]
    assert select_view(a, 0.5) is None
    assert "left failed (timeout)" in describe(a) and "front not visible" in describe(a)


def test_ties_go_to_config_order():
    a = {"left": ok("left", 0.8), "front": ok("front", 0.8), "right": ok("right", 0.8)}
    assert select_view(a, 0.5, ["front", "left", "right"]) == "front"
    assert select_view(a, 0.5, ["right", "front", "left"]) == "right"


def test_all_below_threshold_and_empty():
    assert select_view({"left": ok("left", 0.2)}, 0.5) is None
    assert select_view({}, 0.5) is None
    assert select_view({"left": ok("left", 0.2)}, 0.1) == "left"
