"""Shelf geometry read back from the compiled MjModel matches the paper's numbers."""

from __future__ import annotations

import json

import mujoco
import numpy as np
import pytest

from spacedex.errors import InputError
from spacedex.sim.config import SimConfig
from spacedex.sim.shelf import (
    BOARD_TOPS,
    DEPTH,
    LAYER_SPACING,
    SHELF_VARIANTS,
    SHELVES_DIR,
    TOP_BOARD_Z,
    ShelfDescription,
    add_shelf,
    get_variant,
    load_shelf_description,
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


# -- shelf descriptions ------------------------------------------------------------------------


def _description(**changes) -> dict:
    base = json.loads((SHELVES_DIR / "nominal.json").read_text())
    base.update(changes)
    return {k: v for k, v in base.items() if v is not None}


def test_the_nominal_description_loads_and_builds() -> None:
    d = load_shelf_description("nominal")
    assert isinstance(d, ShelfDescription) and d.name == "nominal" and not d.divider
    assert d.board_tops == BOARD_TOPS and d.depth == DEPTH and d.top_z == TOP_BOARD_Z
    assert d.front_x == SimConfig().shelf_front_x
    spec = mujoco.MjSpec()
    layout = add_shelf(spec, d, d.front_x)
    model = spec.compile()
    tops = [_box(model, f"shelf/board{i}")[1][2] for i in (1, 2, 3)]
    np.testing.assert_allclose(tops, BOARD_TOPS, atol=1e-9)
    assert layout.to_dict() == d.layout().to_dict()
    assert layout.layer(3).ceiling_bottom_z == pytest.approx(TOP_BOARD_Z - d.board_thickness)


def test_the_nominal_shelf_encloses_every_train_shelf() -> None:
    """Every solid of a train variant lies inside the nominal's (the guard's safe side), but
    for the legs (under the bottom board) and the divider, which the nominal leaves out."""
    d = load_shelf_description("nominal")
    spec = mujoco.MjSpec()
    add_shelf(spec, d, FRONT_X)
    m = spec.compile()
    boxes = [_box(m, m.geom(g).name) for g in range(m.ngeom)]
    skipped = ("leg_", "divider")
    for v in variants_for("train"):
        model, _ = _compiled(v.name)
        for g in range(model.ngeom):
            name = model.geom(g).name
            if name.removeprefix("shelf/").startswith(skipped):
                continue
            lo, hi = _box(model, name)
            # Sample the box's corners and centre: each point must be inside some nominal box.
            corners = [np.where([a, b, c], hi, lo) for a in (0, 1) for b in (0, 1) for c in (0, 1)]
            for p in [*corners, (lo + hi) / 2]:
                inside = [np.all(p >= a - 1e-9) and np.all(p <= b + 1e-9) for a, b in boxes]
                assert any(inside), (v.name, name, p)


def test_a_description_file_round_trips(tmp_path) -> None:
    path = tmp_path / "my_shelf.json"
    path.write_text(json.dumps(_description(name=None, front_x=0.5, divider=True)))
    d = load_shelf_description(path)
    assert d.name == "my_shelf" and d.front_x == 0.5 and d.divider
    assert ShelfDescription.from_dict(d.to_dict()) == d
    assert len(d.layout().layer(2).compartments) == 2


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"depth": None}, "depth"),  # missing
        ({"width": "wide"}, "width"),  # not a number
        ({"board_thickness": True}, "board_thickness"),  # a bool is not a number
        ({"lip_height": float("nan")}, "lip_height"),
        ({"board_tops": [0.3, 0.55]}, "board_tops"),
        ({"board_tops": [0.3, 0.25, 0.8]}, "board_tops"),  # not rising
        ({"divider": "no"}, "divider"),
        ({"wall_thickness": 0.5}, "wall_thickness"),
        ({"colour": "red"}, "colour"),  # unknown: a typo is not silently ignored
    ],
)
def test_a_malformed_description_names_the_field(tmp_path, changes, field) -> None:
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(_description(**changes)))
    with pytest.raises(InputError, match=field) as e:
        load_shelf_description(path)
    assert str(path) in str(e.value)


def test_a_description_that_is_not_there_or_not_json_is_named(tmp_path) -> None:
    with pytest.raises(InputError, match="nominal"):
        load_shelf_description(tmp_path / "missing.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(InputError, match="not JSON"):
        load_shelf_description(bad)
