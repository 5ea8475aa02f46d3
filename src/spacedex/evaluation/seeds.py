"""Fixed trial sets, so every method is evaluated on exactly the same scenes (paired trials).

A trial is fully determined by ``(split, base, index)``: its scene seed is ``base + index`` and
its target category, layer and shelf variant are dealt from the index, then passed to
``sample_scene`` as options. The same index therefore always gives the same scene, whatever else
is in the set, on any machine.

Dealing (``trial_spec``): category = CATEGORIES[index % 4]; layer = 1 + (index // 4) % 3, so
every 12 consecutive trials hold each (category, layer) pair once; shelf variant =
cycle[(index + index // 12) % len(cycle)] with cycle = the three train variants (train split)
or held-out, train 1, held-out, train 2, held-out, train 3 (unseen split: half the scenes on the
held-out shelf, as ``sample_scene`` does). The shift by the 12-trial block number moves each
(category, layer) cell through every variant, so variants are balanced within categories and
layers too (unseen-100: 50 held-out, 16-17 per train variant; 12-13 held-out per category). Whether the target starts occluded follows the
scene seed (``SimConfig.occluded_fraction``, 0.6 by default), so occluded scenes are included
in every set; the trial record keeps the truth (blockers, per-view visibility).

Named sets (``SEED_SETS``), each with its role in the validation-before-test discipline
(docs/evaluation.md, "Validation before test"):

==========  ======  ======  ======  ==============================================================
name        split   base    trials  role
==========  ======  ======  ======  ==============================================================
unseen-100  unseen  100000  100     test: the paper's protocol, 25 per category, unseen objects;
                                    evaluated once per reported result, after the choices
val-100     unseen  300000  100     validation: unseen-100's dealing on other scenes; every
                                    setting, recipe, checkpoint and demo scene is chosen here
train-100   train   200000  100     validation (training objects): the protocol on training
                                    objects and shelves
smoke-8     unseen  100000  8       smoke: the first 8 of unseen-100 (2 per category)
unseen-12   unseen  100000  12      smoke: the first 12 of unseen-100, each (category, layer) once
==========  ======  ======  ======  ==============================================================

The smoke sets are subsets of the test set: they check that a pipeline runs, never to choose.
val-100's scene seeds (300000..300099) are apart from the other sets' and far above every seed
range the docs and code use for collection, DAgger and earlier checks (the highest closed one
ends at 60200; reproduce collects from 0:20*episodes; open collection ranges stop after their
episodes); tests/evaluation/test_seeds.py checks both.

An explicit range ``A:B`` (``--seeds``) is indices A..B-1 with base 0 on the chosen split;
its role is ad hoc (neither validation nor test).
"""

from __future__ import annotations

import dataclasses
from typing import Any

from spacedex.errors import InputError
from spacedex.sim.config import CATEGORIES, SPLITS
from spacedex.sim.shelf import variants_for


@dataclasses.dataclass(frozen=True)
class SeedSet:
    name: str
    split: str
    base: int
    n_trials: int
    description: str
    role: str


TEST = "test"
VALIDATION = "validation"
VALIDATION_TRAIN = "validation (training objects)"
SMOKE = "smoke (subsets of the test set; never for choices)"
AD_HOC = "ad hoc (an explicit range; neither validation nor test)"

SEED_SETS: dict[str, SeedSet] = {
    s.name: s
    for s in (
        SeedSet("unseen-100", "unseen", 100_000, 100, "paper protocol, unseen objects", TEST),
        SeedSet("val-100", "unseen", 300_000, 100, "paper protocol, unseen objects", VALIDATION),
        SeedSet(
            "train-100", "train", 200_000, 100, "paper protocol, training objects", VALIDATION_TRAIN
        ),
        SeedSet("smoke-8", "unseen", 100_000, 8, "first 8 trials of unseen-100", SMOKE),
        SeedSet("unseen-12", "unseen", 100_000, 12, "first 12 trials of unseen-100", SMOKE),
    )
}

# What each role is for, said once per report (report.md's header, the compare tables).
_ROLE_USE = {
    TEST: "the TEST set: evaluated once per reported result, after every choice was made on "
    "validation",
    VALIDATION: "the validation set: choose settings, recipes, checkpoints and demo scenes here",
    VALIDATION_TRAIN: "the validation set on training objects and shelves: choose settings, "
    "recipes, checkpoints and demo scenes here",
    SMOKE: "a smoke set, a subset of the test set: it checks that things run, never to choose",
    AD_HOC: "an explicit range, neither validation nor test: for diagnoses, not for choices or "
    "reported results",
}


def seed_set_role(name: str, n_trials: int | None = None) -> str:
    """The role of trial set ``name`` (a ``SEED_SETS`` key, else an explicit range: ad hoc);
    the first ``n_trials`` of the test set only are a smoke set, not a test result."""
    s = SEED_SETS.get(name)
    if s is None:
        return AD_HOC
    if s.role == TEST and n_trials is not None and n_trials < s.n_trials:
        return SMOKE
    return s.role


def describe_seed_set(name: str, n_trials: int | None = None) -> str:
    """One sentence naming the trial set and its role, e.g. for report.md's header."""
    role = seed_set_role(name, n_trials)
    s = SEED_SETS.get(name)
    label = name
    if s is not None and n_trials is not None and n_trials < s.n_trials:
        label = f"the first {n_trials} trials of {name}"
    return f"Trial set: {label}, {_ROLE_USE[role]}."


@dataclasses.dataclass(frozen=True)
class TrialSpec:
    index: int
    split: str
    scene_seed: int
    category: str
    layer: int
    shelf_variant: str

    @property
    def trial_id(self) -> str:
        """Stable identity used for resuming and for pairing trials across methods."""
        return f"{self.split}/{self.scene_seed}/{self.category}/L{self.layer}/{self.shelf_variant}"

    def reset_options(self) -> dict[str, Any]:
        return {
            "split": self.split,
            "scene_seed": self.scene_seed,
            "category": self.category,
            "layer": self.layer,
            "shelf_variant": self.shelf_variant,
        }

    def to_dict(self) -> dict[str, Any]:
        return {**dataclasses.asdict(self), "trial_id": self.trial_id}


def _variant_cycle(split: str) -> list[str]:
    train = [v.name for v in variants_for("train")]
    if split == "train":
        return train
    held = variants_for("unseen")[0].name
    return [x for t in train for x in (held, t)]


def trial_spec(split: str, base: int, index: int) -> TrialSpec:
    if split not in SPLITS:
        raise InputError(f"split={split!r} is not valid; expected one of {list(SPLITS)}")
    if index < 0 or base < 0:
        raise InputError(f"trial index={index} and base={base} must be non-negative")
    cycle = _variant_cycle(split)
    return TrialSpec(
        index=index,
        split=split,
        scene_seed=base + index,
        category=CATEGORIES[index % len(CATEGORIES)],
        layer=1 + (index // len(CATEGORIES)) % 3,
        shelf_variant=cycle[(index + index // 12) % len(cycle)],
    )


def parse_range(text: str, flag: str = "--seeds") -> tuple[int, int]:
    try:
        a, b = (int(x) for x in text.split(":"))
    except ValueError as e:
        raise InputError(f"{flag} {text!r} must look like A:B (two integers, A < B)") from e
    if not 0 <= a < b:
        raise InputError(f"{flag} {text!r} must satisfy 0 <= A < B")
    return a, b


def resolve_trials(
    seed_set: str | None = None,
    seeds: str | None = None,
    split: str | None = None,
    trials: int | None = None,
) -> tuple[str, list[TrialSpec]]:
    """(name of the set, its trials). ``trials`` keeps only the first N of a named set."""
    if seed_set and seeds:
        raise InputError("give either --seed-set or --seeds, not both")
    if seeds:
        a, b = parse_range(seeds)
        sp = split or "unseen"
        specs = [trial_spec(sp, 0, i) for i in range(a, b)]
        name = f"{sp}:{a}:{b}"
    else:
        name = seed_set or "unseen-100"
        if name not in SEED_SETS:
            raise InputError(f"unknown seed set {name!r}; expected one of {sorted(SEED_SETS)}")
        s = SEED_SETS[name]
        if split is not None and split != s.split:
            raise InputError(f"seed set {name!r} is on split {s.split!r}, not {split!r}")
        specs = [trial_spec(s.split, s.base, i) for i in range(s.n_trials)]
    if trials is not None:
        if trials < 1 or trials > len(specs):
            raise InputError(f"--trials {trials} must be in [1, {len(specs)}] for {name!r}")
        specs = specs[:trials]
    return name, specs
