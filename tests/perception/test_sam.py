"""SAM segmenter and the SAM box-propagation tracker on a tiny random SamModel."""

import numpy as np
import pytest
from perception_tiny_models import tiny_sam

from spacedex.errors import InputError
from spacedex.perception import (
    MaskConfig,
    SamBoxPropagationTracker,
    SamSegmenter,
    TargetMaskStream,
    make_segmenter,
)


@pytest.fixture(scope="module")
def sam_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("tiny-sam")
    tiny_sam(d)
    return d


def test_sam_segmenter_mask_shape(sam_dir):
    seg = make_segmenter(MaskConfig(segmenter="sam", sam_model=str(sam_dir)))
    assert isinstance(seg, SamSegmenter)
    image = np.random.default_rng(0).integers(0, 255, (48, 80, 3), dtype=np.uint8)
    mask = seg.segment(image, (10, 10, 40, 30))
    assert mask.shape == (48, 80) and mask.dtype == bool
    with pytest.raises(InputError, match="outside the 80x48 image"):
        seg.segment(image, (10, 10, 90, 30))


class BoxSegmenter:
    """Marks the box itself: lets the propagation test check which box the tracker asks for."""

    def __init__(self):
        self.boxes = []

    def segment(self, image, box):
        self.boxes.append(box)
        m = np.zeros(image.shape[:2], bool)
        x1, y1, x2, y2 = (int(round(v)) for v in box)
        m[y1:y2, x1:x2] = True
        return m


def test_box_propagation_reprompts_with_dilated_previous_box():
    seg = BoxSegmenter()
    tr = SamBoxPropagationTracker(seg, dilation=0.5)
    image = np.zeros((40, 60, 3), np.uint8)
    start = np.zeros((40, 60), bool)
    start[10:20, 20:30] = True
    tr.start(image, start)
    tr.track(image)
    assert seg.boxes[0] == (15.0, 5.0, 35.0, 25.0)


def test_box_propagation_keeps_last_mask_when_lost():
    class Empty:
        def segment(self, image, box):
            return np.zeros(image.shape[:2], bool)

    tr = SamBoxPropagationTracker(Empty())
    image = np.zeros((40, 60, 3), np.uint8)
    start = np.zeros((40, 60), bool)
    start[5:9, 5:9] = True
    tr.start(image, start)
    assert tr.track(image).sum() == 16 and tr.lost_frames == 1
    with pytest.raises(InputError, match="empty"):
        tr.start(image, np.zeros((40, 60), bool))


def test_sam_stream_rgbm(sam_dir):
    # A random SAM's logits are arbitrary; a very low threshold makes its mask non-empty so the
    # whole segment -> track -> RGBM path runs.
    cfg = MaskConfig(
        segmenter="sam",
        tracker="sam_propagation",
        sam_model=str(sam_dir),
        rgbm_size=56,
        mask_threshold=-1e6,
    )
    stream = TargetMaskStream.from_config(cfg)
    image = np.random.default_rng(1).integers(0, 255, (48, 80, 3), dtype=np.uint8)
    rgbm = stream.start(image, (10, 10, 40, 30))
    assert rgbm.shape == (56, 56, 4) and rgbm.dtype == np.uint8 and rgbm[..., 3].any()
    assert stream.step(image).shape == (56, 56, 4)
