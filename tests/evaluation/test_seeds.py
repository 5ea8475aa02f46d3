import re
from collections import Counter
from pathlib import Path

import pytest

from spacedex.errors import InputError
from spacedex.evaluation.compare import compare_runs, render_comparison
from spacedex.evaluation.report import build_summary, render_report
from spacedex.evaluation.seeds import SEED_SETS, SMOKE, resolve_trials, seed_set_role, trial_spec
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


# -- the validation set and the roles ---------------------------------------------------------

REPO = Path(__file__).resolve().parents[2]

# An open range `--seeds A:` collects until its episodes are stored: at most 20 attempts per
# episode (reproduce's bound) for 10,000 episodes, more than any collection here has made.
OPEN_RANGE_REACH = 20 * 10_000
# Scene seed ranges [a, b) the docs and code have used for collection, DAgger and checks, by
# hand (the test also scans the docs and code for every `--seeds A:B`): collect's default
# (`0:`, open), reproduce's default collection (0:20*episodes, shipped recipe 320 episodes), a
# collection of 2000 attempts, held-out checks on unseen scenes, DAgger, divergence probes,
# the state-rollout scenes.
DOCUMENTED_RANGES = [
    (0, OPEN_RANGE_REACH),
    (0, 20 * 320),
    (0, 2000),
    (60000, 60200),
    (10000, 10090),
    (20000, 20006),
    (2000, 2100),
    (1000, 1030),
    (300, 330),
    (268, 273),
]


def _seeds(name):
    return {s.scene_seed for s in resolve_trials(name)[1]}


def _scanned_ranges():
    found = []
    files = [*REPO.glob("docs/*.md"), REPO / "README.md", *REPO.glob("tools/*.py")]
    files += [*REPO.glob("benchmarks/*.py"), *REPO.glob("src/spacedex/**/*.py")]
    for path in files:
        if not path.is_file():
            continue
        for a, b in re.findall(r"--(?:collect-)?seeds[ =]\"?(\d+):(\d*)", path.read_text()):
            found.append((int(a), int(b) if b else int(a) + OPEN_RANGE_REACH))
    return found


def test_val_100_is_dealt_like_unseen_100_on_other_scenes():
    _, val = resolve_trials("val-100")
    _, test = resolve_trials("unseen-100")
    assert len(val) == 100 and all(s.split == "unseen" for s in val)
    cells = [(s.category, s.layer, s.shelf_variant) for s in val]
    assert cells == [(s.category, s.layer, s.shelf_variant) for s in test]
    assert Counter(s.category for s in val) == {c: 25 for c in CATEGORIES}
    assert Counter(s.shelf_variant for s in val)["graphite_compact"] == 50
    assert [s.scene_seed for s in val] == list(range(300_000, 300_100))


def test_val_100_seeds_are_disjoint_from_the_other_sets_and_documented_ranges():
    val = _seeds("val-100")
    for name in SEED_SETS:
        if name != "val-100":
            assert not val & _seeds(name), name
    scanned = _scanned_ranges()
    assert (60000, 60200) in scanned and (10000, 10090) in scanned  # the scan reads the docs
    for a, b in DOCUMENTED_RANGES + scanned:
        assert not val & set(range(a, b)), f"val-100 overlaps the documented seeds {a}:{b}"
    # eval --seeds A:B is base 0, so an explicit range would need indices >= 300000 to reach it
    assert not val & {s.scene_seed for s in resolve_trials(seeds="0:1000")[1]}


def test_every_set_has_a_role_and_the_test_set_is_unseen_100():
    roles = {name: s.role for name, s in SEED_SETS.items()}
    assert roles["unseen-100"] == "test" and roles["val-100"] == "validation"
    assert roles["train-100"] == "validation (training objects)"
    assert roles["smoke-8"] == roles["unseen-12"] == SMOKE and SMOKE.startswith("smoke")
    assert [n for n, r in roles.items() if r == "test"] == ["unseen-100"]
    assert seed_set_role("unseen-100", 12) == SMOKE  # the first 12 of the test set: no result
    assert seed_set_role("val-100", 12) == "validation"
    assert seed_set_role("unseen:3:7").startswith("ad hoc")


def _fake_records(name):
    _, specs = resolve_trials(name, trials=2)
    return [
        {**s.to_dict(), "success": i == 0, "failure": None if i == 0 else "no_grasp",
         "occluded": False, "recoveries": [], "n_recoveries": 0, "chosen_view": "front",
         "steps": 10, "wall_time_s": 1.0, "policy_s": 0.1, "planner_s": 0.01}
        for i, s in enumerate(specs)
    ]  # fmt: skip


@pytest.mark.parametrize(
    ("name", "n", "says"),
    [
        ("unseen-100", 100, "Trial set: unseen-100, the TEST set: evaluated once per reported"),
        ("val-100", 100, "Trial set: val-100, the validation set: choose settings, recipes"),
        ("unseen-100", 2, "Trial set: the first 2 trials of unseen-100, a smoke set"),
    ],
)
def test_report_and_results_name_the_set_and_its_role(name, n, says):
    recs = _fake_records(name)
    ids = [s.trial_id for s in resolve_trials(name, trials=n)[1]]
    s = build_summary(recs, "m", name, ids)
    assert s["seed_set_role"] == seed_set_role(name, n)
    cfg = {"policy": "p", "planner": "sim", "image_size": 32, "max_steps": 10, "agent": {}}
    assert says in render_report(s, cfg, {}, {}, []).splitlines()[2]


def test_compare_tables_name_the_set_and_its_role():
    recs = _fake_records("val-100")
    ids = [r["trial_id"] for r in recs]
    runs = {}
    for m in ("a", "b"):
        s = build_summary(recs, m, "val-100", ids)
        runs[m] = {**s, "trial_ids": ids, "outcomes": {r["trial_id"]: r["success"] for r in recs}}
    text = render_comparison(runs, compare_runs(runs))
    assert "Trial set: the first 2 trials of val-100, the validation set" in text
