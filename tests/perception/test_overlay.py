import numpy as np
from perception_scenes import images_of
from PIL import Image

from spacedex.perception import PlannerConfig, TierAwarePlanner, draw_overlay


def test_overlay_png(scene, tmp_path):
    imgs = images_of(scene)
    plan = TierAwarePlanner(PlannerConfig(sim_confidence_noise_std=0.0)).plan(
        "grab the red soda can", imgs, scene
    )
    out = draw_overlay(imgs, plan, tmp_path / "plan.png")
    assert out.shape == (40, 180, 3)
    assert Image.open(tmp_path / "plan.png").size == (180, 40)
    # The chosen (left) tile is framed in green, the others are not.
    assert tuple(out[39, 30]) == (40, 220, 80) and tuple(out[39, 90]) != (40, 220, 80)


def test_overlay_not_visible(scene, tmp_path):
    imgs = images_of(scene)
    res = TierAwarePlanner(PlannerConfig(confidence_threshold=0.99)).plan(
        "grab the red soda can", imgs, scene
    )
    out = draw_overlay(imgs, res)
    assert out.dtype == np.uint8 and out.shape[1] == 180
