import pytest

from spacedex.perception import BlockerAnswer, PlannerError, ViewAnswer, build_graph
from spacedex.perception.graph import DependencyGraph


def ans(view, target, *blockers):
    return ViewAnswer(
        view=view, status="ok", target=target, box=(0, 0, 1, 1), confidence=0.9,
        blockers=tuple(BlockerAnswer(*b) for b in blockers),
    )  # fmt: skip


def canon(name, where):
    return name.lower()


def test_blockers_before_target_and_chains():
    a = ans(
        "front",
        "can",
        ("box", "in_front_of"),
        ("cup", "on_top_of", "box"),
        ("jar", "beside", "cup"),
    )
    g = build_graph("can", [("can", a)], canon)
    order = g.order()
    assert order[-1] == "can"
    assert order.index("jar") < order.index("cup") < order.index("box") < order.index("can")
    assert g.blocks("cup") == ("box",) and set(g.blockers) == {"box", "cup", "jar"}


def test_union_of_views_and_unrelated_clutter_dropped():
    a = ans("left", "can", ("box", "in_front_of"))
    b = ans("front", "Can", ("bag", "beside"), ("pear", "on_top_of", "plate"))
    g = build_graph("can", [("can", a), ("can", b)], canon)
    assert set(g.blockers) == {"box", "bag"}  # pear blocks plate, which blocks nothing we need
    both = build_graph(
        "can", [("can", a), ("can", ans("right", "can", ("box", "in_front_of")))], canon
    )
    assert both.edges[0].views == ("left", "right")


def test_follow_up_default_blocked_is_the_located_blocker():
    primary = ans("front", "can", ("box", "in_front_of"))
    follow = ans("left", "box", ("cup", "on_top_of"))
    g = build_graph("can", [("can", primary), ("box", follow)], canon)
    assert g.order() == ("cup", "box", "can")


def test_cycle_is_planner_error():
    a = ans(
        "front", "can", ("box", "in_front_of"), ("cup", "beside", "box"), ("box", "beside", "cup")
    )
    g = build_graph("can", [("can", a)], canon)
    with pytest.raises(PlannerError, match="cycle"):
        g.order()
    self_loop = build_graph("can", [("can", ans("front", "can", ("can", "beside")))], canon)
    with pytest.raises(PlannerError, match="cycle"):
        self_loop.order()


def test_no_blockers():
    g = DependencyGraph("can")
    assert (
        g.order() == ("can",) and g.blockers == () and g.to_dict() == {"target": "can", "edges": []}
    )
