import re
import subprocess
from pathlib import Path

import spacedex
from spacedex.provenance import (
    PROVENANCE_FILE,
    log_provenance,
    machine_differences,
    provenance,
    read_provenance,
)


def test_provenance_names_this_checkout_and_machine():
    p = provenance()
    assert p["spacedex"] == spacedex.__version__
    assert p["cpu"] and p["cpu_count"] >= 1 and p["mujoco"] and p["torch"]
    src = Path(spacedex.__file__).resolve().parent
    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=src, capture_output=True, text=True)
    if head.returncode == 0:  # a checkout: the commit is the checkout's, dirty is a bool
        assert p["commit"] == head.stdout.strip() and re.fullmatch(r"[0-9a-f]{40}", p["commit"])
        assert isinstance(p["dirty"], bool)
    else:
        assert p["commit"] is None and p["dirty"] is None


def test_each_start_appends_one_record(tmp_path):
    assert read_provenance(tmp_path) == []
    first = log_provenance(tmp_path, workers=2)
    log_provenance(tmp_path, workers=1)
    starts = read_provenance(tmp_path)
    assert [r["workers"] for r in starts] == [2, 1] and starts[0] == first
    assert len((tmp_path / PROVENANCE_FILE).read_text().splitlines()) == 2


def test_machine_differences_names_the_field_and_each_run():
    a = {"cpu": "EPYC", "mujoco": "4.1.0", "torch": "2.13.0"}
    b = {**a, "cpu": "Xeon"}
    assert machine_differences({"A": [a], "B": [a, a]}) == []
    assert machine_differences({"A": [a], "old": []}) == []  # nothing known of "old"
    (line,) = machine_differences({"A": [a], "B": [b]})
    assert line == "cpu differs (A: EPYC; B: Xeon)"
    (line,) = machine_differences({"resumed": [a, {**a, "torch": "2.14.0"}]})
    assert line.startswith("torch differs (resumed: 2.13.0, 2.14.0")


def test_provenance_tells_cpu_generations_and_kernels_apart():
    p = provenance()
    if Path("/proc/cpuinfo").exists() and "vendor_id" in Path("/proc/cpuinfo").read_text():
        assert re.fullmatch(r"\S+ family \d+ model \d+ stepping \d+", p["cpu_id"])
    import torch

    assert p["torch_cpu_capability"] == torch.backends.cpu.get_cpu_capability()
    assert p["mink"] and p["daqp"]  # the IK's solver stack shapes the scripted motions


def test_a_field_an_older_run_did_not_record_is_not_a_difference():
    old = {"cpu": "EPYC", "mujoco": "4.1.0", "torch": "2.13.0"}
    new = {**old, "cpu_id": "AuthenticAMD family 25 model 1 stepping 1", "mink": "1.3.0"}
    assert machine_differences({"old": [old], "new": [new]}) == []
    (line,) = machine_differences({"new": [new], "other": [{**new, "cpu_id": "X"}]})
    assert line.startswith("cpu_id differs (new: AuthenticAMD family 25")
