"""Scene sampling: determinism, balance, blockers, no initial interpenetration, validation."""

from __future__ import annotations

import collections
import json

import mujoco
import numpy as np
import pytest

from spacedex.errors import ConfigError, InputError
from spacedex.sim.config import CATEGORIES, SimConfig
from spacedex.sim.objects import get_object, objects_for
from spacedex.sim.scene import (
    HAND_LANE,
    RELATIONS,
    TARGET_HAND_ROOM,
    SceneSpec,
    build_scene,
    grasp_side,
    random_paint,
    sample_scene,
)
from spacedex.sim.shelf import SHELF_VARIANTS, get_variant, shelf_layout

CFG = SimConfig()


@pytest.fixture(scope="module")
def train_scenes() -> list[SceneSpec]:
    return [sample_scene(seed, "train", cfg=CFG) for seed in range(200)]


def _compile(scene: SceneSpec) -> mujoco.MjModel:
    spec = mujoco.MjSpec()
    spec.option.timestep = CFG.physics_dt
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    if scene.needs_discrete_integrator:
        spec.option.integrator = mujoco.mjtIntegrator.mjINT_DISCRETE
        spec.option.impratio = CFG.flex_impratio
    else:
        spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
        spec.option.noslip_iterations = CFG.noslip_iterations
    build_scene(scene, spec, CFG)
    return spec.compile()


def test_deterministic_from_seed() -> None:
    assert sample_scene(11, cfg=CFG) == sample_scene(11, cfg=CFG)
    assert sample_scene(11, "unseen", cfg=CFG) == sample_scene(11, "unseen", cfg=CFG)
    assert sample_scene(11, cfg=CFG) != sample_scene(12, cfg=CFG)


def test_blocked_share_and_relations(train_scenes: list[SceneSpec]) -> None:
    blocked = sum(bool(s.blockers) for s in train_scenes) / len(train_scenes)
    assert blocked >= max(0.5, CFG.occluded_fraction - 0.05)
    relations = collections.Counter(b[1] for s in train_scenes for b in s.blockers)
    assert set(relations) == set(RELATIONS)
    for s in train_scenes:
        bodies = {o.body: o for o in s.objects}
        for body, relation, direction in s.blockers:
            assert body in bodies and body != "obj0"
            assert relation in RELATIONS
            assert direction in {"front", "left", "right", "above"}
            if relation == "on_top_of":
                assert get_object(s.target).stackable
                assert bodies[body].position[2] > s.target_object.position[2]


def test_layers_and_categories_balanced(train_scenes: list[SceneSpec]) -> None:
    layers = collections.Counter(s.layer for s in train_scenes)
    cats = collections.Counter(s.category for s in train_scenes)
    assert set(layers) == {1, 2, 3} and set(cats) == set(CATEGORIES)
    assert max(layers.values()) - min(layers.values()) <= 0.1 * len(train_scenes)
    assert max(cats.values()) - min(cats.values()) <= 0.1 * len(train_scenes)


def test_splits_and_distractor_counts(train_scenes: list[SceneSpec]) -> None:
    for s in train_scenes:
        assert SHELF_VARIANTS[s.shelf_variant].split == "train"
        assert CFG.min_distractors <= len(s.objects) - 1 <= CFG.max_distractors
        assert all(get_object(o.key).split == "train" for o in s.objects)
        assert len({o.name for o in s.objects}) == len(s.objects)
        assert [o.body for o in s.objects] == [f"obj{i}" for i in range(len(s.objects))]
    unseen = [sample_scene(seed, "unseen", cfg=CFG) for seed in range(40)]
    assert all(get_object(o.key).split == "unseen" for s in unseen for o in s.objects)
    assert {SHELF_VARIANTS[s.shelf_variant].split for s in unseen} == {"train", "unseen"}


def test_scene_serialises_to_json() -> None:
    d = json.loads(json.dumps(sample_scene(3, cfg=CFG).to_dict()))
    assert d["objects"][0]["body"] == "obj0" and d["target"] == d["objects"][0]["key"]


def test_options_are_honoured() -> None:
    target = objects_for("unseen", "cuboid")[0]
    s = sample_scene(5, "unseen", layer=3, target=target.key, shelf_variant="oak_plain", cfg=CFG)
    assert (s.layer, s.target, s.shelf_variant, s.category) == (
        3,
        target.key,
        "oak_plain",
        "cuboid",
    )
    s = sample_scene(5, layer=2, category="spherical", cfg=CFG)
    assert (s.layer, s.category) == (2, "spherical")


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"split": "test"}, "unseen"),
        ({"layer": 4}, r"\[1, 2, 3\]"),
        ({"category": "liquid"}, "deformable"),
        ({"target": "unicorn"}, "soda_can"),
        ({"shelf_variant": "ikea"}, "oak_plain"),
        ({"target": objects_for("unseen")[0].key}, "not in split 'train'"),
        (
            {"target": objects_for("train", "cuboid")[0].key, "category": "spherical"},
            "not a spherical",
        ),
    ],
)
def test_bad_options_raise_input_error(kwargs: dict, match: str) -> None:
    with pytest.raises(InputError, match=match):
        sample_scene(0, cfg=CFG, **kwargs)


def test_no_initial_interpenetration_and_objects_rest_on_boards() -> None:
    seeds = list(range(24))
    for seed in seeds:
        scene = sample_scene(seed, "train" if seed % 2 else "unseen", cfg=CFG)
        model = _compile(scene)
        data = mujoco.MjData(model)
        mujoco.mj_forward(model, data)
        for c in data.contact[: data.ncon]:
            assert c.dist > -1e-3, (seed, c.geom, c.flex, c.dist)
        layout_tops = {1: 0.30, 2: 0.55, 3: 0.80}
        for o in scene.objects:
            bottom = o.position[2] - o.extents[2] / 2
            stacked = any(b[0] == o.body and b[1] == "on_top_of" for b in scene.blockers)
            if not stacked:
                assert bottom == pytest.approx(layout_tops[o.layer], abs=1e-6)
        if not scene.needs_discrete_integrator:  # rigid scenes are cheap: check they stay put
            for _ in range(250):
                mujoco.mj_step(model, data)
            for o in scene.objects:
                moved = np.linalg.norm(data.body(o.body).xpos - np.asarray(o.position))
                assert moved < 5e-3, (seed, o.name, moved)


def test_hand_lane_beside_the_target_holds_only_beside_blockers(
    train_scenes: list[SceneSpec],
) -> None:
    """Every object on the target's layer that stands in the hand's lane (its grasp side, from
    the shelf front to the target's far end) is recorded as a blocker "beside" it, and beside
    blockers stand only on that side."""
    for s in train_scenes:
        t = s.target_object
        side = grasp_side(t.category, t.extents[2])
        hx, hy = _footprint(t)
        blockers = {b[0]: b[1] for b in s.blockers}
        for o in s.objects[1:]:
            if o.layer != t.layer or blockers.get(o.body) in ("on_top_of", "in_front_of"):
                continue
            ox, oy = _footprint(o)
            dy = (o.position[1] - t.position[1]) * side
            gap = dy - hy - oy
            in_lane = dy > 0 and gap < HAND_LANE and o.position[0] - ox < t.position[0] + hx
            in_lane &= o.position[0] + ox > t.position[0] - hx  # beside, not in front
            if in_lane:
                assert blockers.get(o.body) == "beside", (s.seed, o.name)
            if blockers.get(o.body) == "beside":
                assert dy > 0, (s.seed, o.name, "beside on the side the hand does not use")


def test_blockers_beside_or_in_front_can_themselves_be_grasped(
    train_scenes: list[SceneSpec],
) -> None:
    """A blocker the hand takes from the side keeps the room a target has on its own grasp side
    (to the wall or divider), and a beside blocker is taken on its side away from the target:
    otherwise removing it needs a hand where none fits."""
    checked = 0
    for s in train_scenes:
        t = s.target_object
        t_side = grasp_side(t.category, t.extents[2])
        layout = shelf_layout(get_variant(s.shelf_variant), CFG.shelf_front_x)
        bodies = {o.body: o for o in s.objects}
        for body, relation, _where in s.blockers:
            if relation == "on_top_of":
                continue
            o = bodies[body]
            side = grasp_side(o.category, o.extents[2])
            if relation == "beside":
                assert side == t_side, (s.seed, o.name, "grasped on the side facing the target")
            _, oy = _footprint(o)
            y = o.position[1]
            comp = next(c for c in layout.layer(o.layer).compartments if c.y_min <= y <= c.y_max)
            room = comp.y_max - (y + oy) if side > 0 else y - oy - comp.y_min
            assert room >= TARGET_HAND_ROOM - 1e-6, (s.seed, o.name, relation, room)
            checked += 1
    assert checked > 50


def _footprint(o) -> tuple[float, float]:
    from spacedex.sim.scene import _half_footprint

    return _half_footprint(get_object(o.key), o.yaw)


def test_shelf_paint_overrides_change_only_the_colour() -> None:
    scene = sample_scene(0, "unseen", cfg=CFG, shelf_variant="graphite_compact")
    oak = get_variant("oak_plain").rgba

    def shelf_geoms(cfg: SimConfig, scene=scene) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        spec = mujoco.MjSpec()
        build_scene(scene, spec, cfg)
        m = spec.compile()
        ids = [i for i in range(m.ngeom) if (m.geom(i).name or "").startswith("shelf/")]
        return m.geom_rgba[ids], m.geom_size[ids], m.geom_friction[ids]

    rgba, size, friction = shelf_geoms(CFG)
    np.testing.assert_allclose(rgba, np.tile(get_variant("graphite_compact").rgba, (len(rgba), 1)))
    rgba2, size2, friction2 = shelf_geoms(SimConfig(shelf_rgba=oak))
    np.testing.assert_allclose(rgba2, np.tile(oak, (len(rgba2), 1)))
    np.testing.assert_array_equal(size2, size)  # the same shelf, only its paint differs
    np.testing.assert_array_equal(friction2, friction)
    with pytest.raises(ConfigError, match=r"shelf_rgba=\(1.5, 0.0, 0.0\)"):
        SimConfig(shelf_rgba=(1.5, 0.0, 0.0))

    # Random paint: train scenes get their seed's colour, the unseen split keeps its finish.
    paint = SimConfig(shelf_paint="random")
    np.testing.assert_allclose(shelf_geoms(paint)[0][0], get_variant("graphite_compact").rgba)
    train = sample_scene(5, "train", cfg=CFG)
    rgba3, size3, _ = shelf_geoms(paint, train)
    np.testing.assert_allclose(rgba3, np.tile(random_paint(5), (len(rgba3), 1)))
    np.testing.assert_array_equal(size3, shelf_geoms(CFG, train)[1])
    assert random_paint(5) == random_paint(5) != random_paint(6)
    assert sample_scene(5, "train", cfg=paint) == train  # the scene's own draws are unchanged
    colours = np.array([random_paint(s)[:3] for s in range(200)])
    assert colours.min() >= 0.0 and colours.max() <= 1.0 and colours.std(axis=0).min() > 0.1
