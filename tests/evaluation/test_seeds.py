from collections import Counter

import pytest

from spacedex.errors import InputError
from spacedex.evaluation.seeds import SEED_SETS, resolve_trials, trial_spec
from spacedex.sim.config import CATEGORIES
from spacedex.sim.scene import sample_scene


def test_unseen_100_is_balanced():
    name, specs = resolve_trials("unseen-100")
    assert name == "unseen-100" and len(specs) == 100
    assert Counter(s.category for s in specs) == {c: 25 for c in CATEGORIES}
    layers = Counter(s.layer for s in specs)
    assert set(layers) == {1, 2, 3} and max(layers.values()) - min(layers.values()) <= 4
    for c in CATEGORIES:  # layers balanced inside each category: 9/8/8
        per = Counter(s.layer for s in specs if s.category == c)
        assert sorted(per.values()) == [8, 8, 9]
    variants = Counter(s.shelf_variant for s in specs)
    assert variants["graphite_compact"] == 50  # half on the held-out shelf
    assert all(15 <= variants[v] <= 18 for v in variants if v != "graphite_compact")
    assert len({s.trial_id for s in specs}) == 100
    assert all(s.split == "unseen" for s in specs)


def test_every_12_trials_cover_each_cell_once():
    _, specs = resolve_trials("train-100")
    block = specs[12:24]
    assert len({(s.category, s.layer) for s in block}) == 12


def test_seed_sets_deterministic_and_prefixes():
    a = resolve_trials("unseen-100")[1]
    b = resolve_trials("unseen-100")[1]
    assert a == b
    assert resolve_trials("smoke-8")[1] == a[:8]
    assert resolve_trials("unseen-12")[1] == a[:12]
    assert resolve_trials("unseen-100", trials=5)[1] == a[:5]
    assert set(SEED_SETS) >= {"unseen-100", "train-100", "smoke-8"}


def test_same_trial_same_scene_and_options_applied():
    s = trial_spec("unseen", 100_000, 7)
    one = sample_scene(
        s.scene_seed,
        s.split,
        **{
            k: v
            for k, v in s.reset_options().items()
            if k in ("category", "layer", "shelf_variant")
        },
    )
    two = sample_scene(
        s.scene_seed, s.split, category=s.category, layer=s.layer, shelf_variant=s.shelf_variant
    )
    assert one == two
    assert (one.category, one.layer, one.shelf_variant) == (s.category, s.layer, s.shelf_variant)


def test_explicit_range_and_errors():
    name, specs = resolve_trials(seeds="3:7", split="train")
    assert name == "train:3:7" and [s.scene_seed for s in specs] == [3, 4, 5, 6]
    with pytest.raises(InputError, match="A:B"):
        resolve_trials(seeds="3-7")
    with pytest.raises(InputError, match="0 <= A < B"):
        resolve_trials(seeds="7:3")
    with pytest.raises(InputError, match="unknown seed set 'nope'"):
        resolve_trials("nope")
    with pytest.raises(InputError, match="not both"):
        resolve_trials("smoke-8", "0:3")
    with pytest.raises(InputError, match="is on split 'unseen'"):
        resolve_trials("smoke-8", split="train")
    with pytest.raises(InputError, match=r"\[1, 8\]"):
        resolve_trials("smoke-8", trials=9)
