"""Policies by Hugging Face Hub id (from a cache laid out as huggingface_hub lays it, offline),
push_to_hub through a mocked HfApi, and the Hub metadata header of model cards."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
from policy_helpers import make_obs

from spacedex.errors import InputError
from spacedex.hub import (
    ALLOW_DOWNLOAD_ENV,
    card_with_metadata,
    parse_hub_id,
    push_checkpoint,
    read_card_metadata,
    resolve_pretrained,
)
from spacedex.policy import SpaceDexPolicy, load_policy

COMMIT = "0123456789abcdef0123456789abcdef01234567"
REPO = "someone/spacedex-tiny"


def add_to_cache(cache: Path, repo_id: str, folder: Path, commit: str = COMMIT, ref="main"):
    """Put ``folder``'s files in ``cache`` as a download would: blobs named by their hash,
    a snapshot of relative symlinks to them, and refs/REF holding the commit."""
    repo = cache / ("models--" + repo_id.replace("/", "--"))
    snap = repo / "snapshots" / commit
    (repo / "blobs").mkdir(parents=True, exist_ok=True)
    snap.mkdir(parents=True, exist_ok=True)
    for f in folder.iterdir():
        if (snap / f.name).exists():
            continue
        digest = hashlib.sha256(f.read_bytes()).hexdigest()
        (repo / "blobs" / digest).write_bytes(f.read_bytes())
        (snap / f.name).symlink_to(Path("..", "..", "blobs", digest))
    (repo / "refs").mkdir(exist_ok=True)
    (repo / "refs" / ref).write_text(commit)
    return snap


@pytest.fixture
def no_downloads(monkeypatch):
    monkeypatch.delenv(ALLOW_DOWNLOAD_ENV, raising=False)


@pytest.fixture
def cached(tmp_path, tiny_policy, no_downloads):
    tiny_policy.save_pretrained(tmp_path / "ckpt")
    (tmp_path / "ckpt" / "agent.json").write_text(json.dumps({"shelf_guard": True}))
    add_to_cache(tmp_path / "hub", REPO, tmp_path / "ckpt")
    return tmp_path / "hub"


def test_hub_ids_are_told_apart_from_paths():
    assert parse_hub_id("owner/name") == ("owner/name", None)
    assert parse_hub_id("owner/name@v1.0") == ("owner/name", "v1.0")
    assert parse_hub_id(f"o-1/n_2.x@{COMMIT}") == ("o-1/n_2.x", COMMIT)
    for not_an_id in ("name", "a/b/c", "/abs/path", "./rel/x", "~/x", "a--b/c", "a/b..c", "a/"):
        assert parse_hub_id(not_an_id) is None, not_an_id


def test_a_policy_loads_from_the_hub_cache_offline(cached, tiny_policy):
    policy = SpaceDexPolicy.from_pretrained(REPO, cache_dir=cached)
    assert policy.cfg == tiny_policy.cfg
    obs = make_obs(tiny_policy.cfg)
    assert np.array_equal(policy.predict_chunk(obs, seed=1), tiny_policy.predict_chunk(obs, seed=1))
    # A revision: a tag's ref, or the commit itself, in the spec or as an argument.
    add_to_cache(cached, REPO, resolve_pretrained(REPO, cache_dir=cached), ref="v1")
    for spec, rev in ((f"{REPO}@v1", None), (REPO, "v1"), (f"{REPO}@{COMMIT}", None)):
        path = resolve_pretrained(spec, revision=rev, cache_dir=cached)
        assert path.name == COMMIT and (path / "model.safetensors").is_file()
    with pytest.raises(InputError, match="names revision 'v1' but revision='v2'"):
        resolve_pretrained(f"{REPO}@v1", revision="v2", cache_dir=cached)


def test_an_uncached_hub_id_is_one_line_saying_how_to_get_it(cached, monkeypatch):
    for spec in ("nobody/nothing", f"{REPO}@v9"):
        with pytest.raises(InputError) as e:
            SpaceDexPolicy.from_pretrained(spec, cache_dir=cached)
        msg = str(e.value)
        assert "\n" not in msg and repr(spec) in msg and f"{ALLOW_DOWNLOAD_ENV}=1" in msg
        assert f"hf download {spec.split('@')[0]}" in msg
    with pytest.raises(InputError, match="not a Hugging Face Hub id"):
        SpaceDexPolicy.from_pretrained("/no/such/dir")


def test_a_directory_that_exists_wins_over_a_hub_id(tmp_path, tiny_policy, monkeypatch, cached):
    monkeypatch.chdir(tmp_path)
    local = Path("someone") / "spacedex-tiny"
    tiny_policy.save_pretrained(local)
    assert resolve_pretrained(REPO, cache_dir=cached) == local


def test_eval_resolves_a_hub_id_with_its_agent_settings(cached, monkeypatch, tmp_path):
    import huggingface_hub.constants

    from spacedex.evaluation.cli import build_parser, config_from_args
    from spacedex.evaluation.policies import checkpoint_dir, describe_policy, load_eval_policy

    monkeypatch.setattr(huggingface_hub.constants, "HF_HUB_CACHE", str(cached))
    assert checkpoint_dir(REPO).name == COMMIT
    assert isinstance(load_eval_policy(REPO), SpaceDexPolicy)
    assert isinstance(load_policy(REPO), SpaceDexPolicy)
    cfg = config_from_args(
        build_parser().parse_args(["--policy", REPO, "--out", str(tmp_path / "e")])
    )
    assert cfg.agent.shelf_guard  # the Hub checkpoint's agent.json
    assert describe_policy(REPO) == "spacedex-tiny"
    with pytest.raises(InputError, match="nobody/nothing"):
        load_eval_policy("nobody/nothing")


class FakeApi:
    """HfApi's two calls push_checkpoint makes, recording what would be uploaded."""

    def __init__(self):
        self.repos, self.uploads = [], []

    def create_repo(self, repo_id, **kw):
        self.repos.append((repo_id, kw))

    def upload_folder(self, *, repo_id, folder_path, **kw):
        files = {p.name: p.read_bytes() for p in Path(folder_path).iterdir()}
        self.uploads.append((repo_id, files, kw))
        return "commit-info"


def test_push_to_hub_uploads_the_checkpoint_with_a_card(tiny_policy, tmp_path, cached):
    api = FakeApi()
    assert tiny_policy.push_to_hub(REPO, private=True, api=api) == "commit-info"
    assert api.repos == [(REPO, {"repo_type": "model", "private": True, "exist_ok": True})]
    ((repo, files, kw),) = api.uploads
    assert repo == REPO and kw["repo_type"] == "model"
    assert set(files) == {"config.json", "model.safetensors", "README.md"}
    card = files["README.md"].decode()
    meta = read_card_metadata(card)
    assert meta["license"] == "apache-2.0" and meta["library_name"] == "spacedex"
    assert {"robotics", "dexterous-grasping", "diffusion-policy"} <= set(meta["tags"])
    assert f"load_policy('{REPO}')" in card
    # What was uploaded loads back as the same policy (here from a fake cache of it).
    up = tmp_path / "uploaded"
    up.mkdir()
    for name, data in files.items():
        (up / name).write_bytes(data)
    add_to_cache(cached, "someone/pushed", up)
    assert SpaceDexPolicy.from_pretrained("someone/pushed", cache_dir=cached).cfg == tiny_policy.cfg


def test_push_checkpoint_sends_the_folder_as_it_is_plus_the_header(tiny_policy, tmp_path):
    ckpt = tiny_policy.save_pretrained(tmp_path / "ckpt")
    (ckpt / "README.md").write_text("# my model\n\nnumbers\n")
    (ckpt / "agent.json").write_text("{}\n")
    (ckpt / ".spacedex.lock").write_text("")
    api = FakeApi()
    push_checkpoint(ckpt, "me/model", api=api, commit_message="first")
    ((_, files, kw),) = api.uploads
    assert set(files) == {"config.json", "model.safetensors", "README.md", "agent.json"}
    assert kw["commit_message"] == "first"
    assert files["README.md"].decode().endswith("# my model\n\nnumbers\n")
    assert read_card_metadata(files["README.md"].decode())["library_name"] == "spacedex"
    assert (ckpt / "README.md").read_text() == "# my model\n\nnumbers\n"  # the source is kept
    with pytest.raises(InputError, match="OWNER/NAME"):
        push_checkpoint(ckpt, "not-an-id", api=api)
    with pytest.raises(InputError, match="model.safetensors missing"):
        push_checkpoint(tmp_path, "me/model", api=api)


def test_card_header_keeps_the_cards_own_fields_and_merges_tags():
    text = "---\nlicense: mit\ntags:\n- mine\n---\n# card\n"
    meta = read_card_metadata(card_with_metadata(text))
    assert meta["license"] == "mit" and meta["library_name"] == "spacedex"
    assert meta["tags"][0] == "mine" and "robotics" in meta["tags"]
    with pytest.raises(InputError, match="not valid YAML"):
        card_with_metadata("---\n[unclosed\n---\n# card\n")


@pytest.mark.parametrize("name", ["spacedex-cpu", "dexgraspvla-cpu"])
def test_the_shipped_card_has_the_hub_header(name):
    from spacedex.checkpoints import shipped_checkpoint

    meta = read_card_metadata((shipped_checkpoint(name) / "README.md").read_text())
    assert meta["model-index"][0]["name"] == name
    assert meta["license"] == "apache-2.0" and meta["library_name"] == "spacedex"
    assert {"robotics", "dexterous-grasping", "diffusion-policy"} <= set(meta["tags"])
    (unseen, val) = meta["model-index"][0]["results"]
    assert unseen["dataset"]["type"] == "spacedex-unseen-100"
    assert val["dataset"]["type"] == "spacedex-val-100"
    for result in (unseen, val):
        (metric,) = result["metrics"]
        # The figure is whatever was last measured; the header must say what it is and under
        # which oracles, and be a percentage.
        assert 0.0 <= float(metric["value"]) <= 100.0
        assert "oracle" in metric["name"] and "%" in metric["name"]


def test_downloads_only_when_allowed(cached, monkeypatch, tmp_path):
    import huggingface_hub

    calls = []

    def fake_download(repo_id, **kw):
        calls.append(kw["local_files_only"])
        return str(tmp_path)

    monkeypatch.setattr(huggingface_hub, "snapshot_download", fake_download)
    resolve_pretrained("a/b")
    monkeypatch.setenv(ALLOW_DOWNLOAD_ENV, "1")
    resolve_pretrained("a/b")
    resolve_pretrained("a/b", allow_download=False)
    assert calls == [True, False, True]
