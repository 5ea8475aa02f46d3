import json

import numpy as np
import pytest
from perception_scenes import build_scene, images_of

from spacedex.errors import InputError
from spacedex.perception import PlannerConfig, SimGroundedVLM


def backend(scene, **kw):
    return SimGroundedVLM(PlannerConfig(sim_confidence_noise_std=kw.pop("noise", 0.0), **kw), scene)


def test_box_is_visible_pixels_and_confidence_the_ratio(scene):
    b = backend(scene)
    imgs = images_of(scene)
    front = b.query("front", imgs["front"], "grab the red soda can")
    # In front the cereal box (and a corner of the cup) hide about half of the can.
    vis = scene.views["front"].seg == 0
    assert front.ok and front.target == "red soda can"
    ys, xs = np.nonzero(vis)
    assert front.box == (xs.min(), ys.min(), xs.max() + 1, ys.max() + 1)
    assert front.confidence == pytest.approx(vis.sum() / 100)
    left = b.query("left", imgs["left"], "grab the red soda can")
    assert left.confidence == pytest.approx((scene.views["left"].seg == 0).sum() / 100)
    assert left.layer == 2
    right = b.query("right", imgs["right"], "grab the red soda can")
    assert right.status == "not_visible" and right.confidence == 0.0


def test_reply_is_json_text_through_the_parser(scene):
    b = backend(scene)
    reply = b.complete("front", images_of(scene)["front"], "grab the red soda can", None)
    data = json.loads(reply.text)
    assert set(data) >= {"target", "bbox_2d", "confidence", "blocked_by"}
    assert reply.sent_wh == (60, 40)


def test_relations_reported_with_chain(scene):
    a = backend(scene).query("front", images_of(scene)["front"], "grab the red soda can")
    got = {(x.name, x.relation, x.blocks) for x in a.blockers}
    assert got == {
        ("green cereal box", "in_front_of", None),
        ("blue cup", "on_top_of", "green cereal box"),
    }
    box = next(x for x in a.blockers if x.name == "green cereal box").box
    assert box == (14.0, 12.0, 26.0, 30.0)


def test_noise_seeded_deterministic_and_clipped(scene):
    imgs = images_of(scene)
    runs = []
    for _ in range(2):
        b = backend(scene, noise=0.2, seed=7)
        runs.append(
            [b.query("left", imgs["left"], "grab the red soda can").confidence for _ in range(20)]
        )
    assert runs[0] == runs[1]
    assert len(set(runs[0])) > 5 and all(0.0 <= c <= 1.0 for c in runs[0])
    assert 1.0 in runs[0]  # 0.9 + N(0, 0.2) is clipped at 1 in some of 20 draws
    other = backend(scene, noise=0.2, seed=8)
    assert other.query("left", imgs["left"], "grab the red soda can").confidence != runs[0][0]


def test_unknown_object_is_failed_view_with_reason(scene):
    a = backend(scene).query("front", images_of(scene)["front"], "grab the purple unicorn")
    assert a.status == "failed" and "no object in the scene matches" in a.reason


def test_needs_matching_scene_and_image(scene):
    b = SimGroundedVLM(PlannerConfig())
    with pytest.raises(InputError, match="needs scene truth"):
        b.query("front", images_of(scene)["front"], "grab the can")
    b.set_scene(scene)
    with pytest.raises(InputError, match="segmentation is"):
        b.query("front", np.zeros((10, 10, 3), np.uint8), "grab the can")
    with pytest.raises(InputError, match="no scene truth"):
        b.query("top", images_of(scene)["front"], "grab the can")


def test_target_outside_image():
    s = build_scene()
    s.views["right"].unoccluded_pixels["red soda can"] = 0
    a = SimGroundedVLM(PlannerConfig(), s).query("right", images_of(s)["right"], "red soda can")
    assert a.status == "not_visible" and "outside the image" in a.reason
