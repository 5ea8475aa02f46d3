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
