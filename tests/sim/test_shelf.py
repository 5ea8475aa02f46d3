"""Shelf geometry read back from the compiled MjModel matches the paper's numbers."""

from __future__ import annotations

import json

import mujoco
import numpy as np
import pytest

from spacedex.errors import InputError
from spacedex.sim.shelf import (
    BOARD_TOPS,
    DEPTH,
    LAYER_SPACING,
    SHELF_VARIANTS,
    TOP_BOARD_Z,
    add_shelf,
    get_variant,
    variants_for,
)

FRONT_X = 0.42


def _compiled(name: str) -> tuple[mujoco.MjModel, object]:
    spec = mujoco.MjSpec()
    layout = add_shelf(spec, SHELF_VARIANTS[name], FRONT_X)
    return spec.compile(), layout


def _box(model: mujoco.MjModel, name: str) -> tuple[np.ndarray, np.ndarray]:
    g = model.geom(name)
    # Shelf geoms are axis-aligned boxes in a body at the origin: world lo/hi from pos, size.
    return g.pos - g.size, g.pos + g.size


def test_three_train_variants_and_one_unseen() -> None:
    assert len(variants_for("train")) == 3
    assert len(variants_for("unseen")) == 1
    assert len({v.rgba for v in SHELF_VARIANTS.values()}) == 4


@pytest.mark.parametrize("name", sorted(SHELF_VARIANTS))
def test_board_tops_depth_and_spacing(name: str) -> None:
    model, layout = _compiled(name)
    tops = [_box(model, f"shelf/board{i}")[1][2] for i in (1, 2, 3)]
    np.testing.assert_allclose(tops, BOARD_TOPS, atol=1e-3)
    np.testing.assert_allclose(np.diff(tops), LAYER_SPACING, atol=1e-3)
    assert _box(model, "shelf/top")[1][2] == pytest.approx(TOP_BOARD_Z, abs=1e-3)
    lo, hi = _box(model, "shelf/wall_left")
    assert hi[0] - lo[0] == pytest.approx(DEPTH, abs=1e-3)
    assert lo[0] == pytest.approx(FRONT_X, abs=1e-6)
    # Board thickness grows downward; each layer's ceiling is the underside of the next board.
    t = SHELF_VARIANTS[name].board_thickness
    for i, layer in enumerate(layout.layers, start=1):
        assert layer.board_top_z == pytest.approx(BOARD_TOPS[i - 1])
        ceiling = f"shelf/board{i + 1}" if i < 3 else "shelf/top"
        assert _box(model, ceiling)[0][2] == pytest.approx(layer.ceiling_bottom_z, abs=1e-6)
        assert layer.clearance == pytest.approx(LAYER_SPACING - t)


@pytest.mark.parametrize("name", sorted(SHELF_VARIANTS))
def test_every_shelf_geom_collides_and_stands_on_the_ground(name: str) -> None:
    model, _ = _compiled(name)
    body = model.body("shelf").id
    geoms = [g for g in range(model.ngeom) if model.geom_bodyid[g] == body]
    assert geoms
    for g in geoms:
        assert model.geom(g).name.startswith("shelf/")
        assert model.geom_contype[g] and model.geom_conaffinity[g]
    lowest = min(_box(model, model.geom(g).name)[0][2] for g in geoms)
    assert lowest == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize("name", sorted(SHELF_VARIANTS))
def test_interior_is_free_of_walls_lip_and_divider(name: str) -> None:
    model, layout = _compiled(name)
    v = SHELF_VARIANTS[name]
    for layer in layout.layers:
        for comp in layer.compartments:
            assert layer.interior.x_min <= comp.x_min and comp.x_max <= layer.interior.x_max
            # No shelf geom intersects the compartment's free volume.
            for g in range(model.ngeom):
                lo, hi = _box(model, model.geom(g).name)
                overlap = (
                    lo[0] < comp.x_max - 1e-9
                    and hi[0] > comp.x_min + 1e-9
                    and lo[1] < comp.y_max - 1e-9
                    and hi[1] > comp.y_min + 1e-9
                    and lo[2] < layer.ceiling_bottom_z - 1e-9
                    and hi[2] > layer.board_top_z + 1e-9
                )
                assert not overlap, (name, layer.index, model.geom(g).name)
        assert len(layer.compartments) == (2 if v.divider else 1)
        if v.lip_height > 0:
            assert model.geom(f"shelf/lip{layer.index}") is not None


def test_layout_serialises_to_json() -> None:
    _, layout = _compiled("steel_lipped")
    d = json.loads(json.dumps(layout.to_dict()))
    assert d["variant"] == "steel_lipped"
    assert [layer["board_top_z"] for layer in d["layers"]] == list(BOARD_TOPS)


def test_bad_variant_and_split_are_named() -> None:
    with pytest.raises(InputError, match="oak_plain"):
        get_variant("nope")
    with pytest.raises(InputError, match="unseen"):
        variants_for("val")
