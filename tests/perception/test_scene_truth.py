import numpy as np
import pytest
from perception_scenes import build_scene

from spacedex.errors import InputError
from spacedex.perception import BlockRelation, ObjectTruth, SceneTruth, ViewTruth


def test_scene_builds_and_indexes(scene):
    assert scene.names[0] == "red soda can"
    assert scene.index("blue cup") == 2
    assert scene.views["front"].seg.dtype == np.int32
    with pytest.raises(InputError, match="no object named 'mug'"):
        scene.index("mug")


def test_view_truth_shapes_are_checked():
    rgb = np.zeros((4, 5, 3), np.uint8)
    with pytest.raises(InputError, match=r"expected \(4, 5\)"):
        ViewTruth("front", rgb, np.zeros((4, 6), np.int32), {})
    with pytest.raises(InputError, match=r"\(H, W, 3\) uint8"):
        ViewTruth("front", rgb.astype(np.float32), np.zeros((4, 5), np.int32), {})
    with pytest.raises(InputError, match=">= 0"):
        ViewTruth("front", rgb, np.zeros((4, 5), np.int32), {"a": -1})


def test_scene_truth_rejects_bad_indices_names_and_relations():
    obj = ObjectTruth("a", "cuboid", 1, (0.5, 0, 0.3), (0.1, 0.1, 0.1))
    rgb = np.zeros((4, 5, 3), np.uint8)
    bad_seg = np.full((4, 5), 3, np.int32)
    with pytest.raises(InputError, match="index into the 1 objects"):
        SceneTruth((obj,), {"front": ViewTruth("front", rgb, bad_seg, {})})
    with pytest.raises(InputError, match="unique"):
        SceneTruth((obj, obj), {})
    with pytest.raises(InputError, match="unknown object 'b'"):
        SceneTruth((obj,), {}, (BlockRelation("b", "a", "beside"),))
    with pytest.raises(InputError, match="relation='behind'"):
        BlockRelation("b", "a", "behind")
    with pytest.raises(InputError, match="layer=4"):
        ObjectTruth("a", "cuboid", 4, (0, 0, 0), (1, 1, 1))
    with pytest.raises(InputError, match="category='toy'"):
        ObjectTruth("a", "toy", 1, (0, 0, 0), (1, 1, 1))


def test_relations_default_scene_is_valid():
    s = build_scene()
    assert {r.relation for r in s.relations} == {"in_front_of", "on_top_of"}
