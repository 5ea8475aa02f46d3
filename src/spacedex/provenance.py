"""Where a run ran: the code version, the library versions and the CPU.

Evaluation, training and collection each append one record to ``provenance.jsonl`` in their
output directory at every start or resume, so a run resumed under other code keeps both. The CPU
matters: MuJoCo and torch sum in a different order on different CPUs, so the same config and
seed can take another trajectory on another machine, and a paired comparison across machines
compares more than the methods.
"""

from __future__ import annotations

import datetime
import os
import platform
import subprocess
import sys
from importlib import metadata
from pathlib import Path
from typing import Any

from spacedex.io import append_jsonl, read_jsonl

PROVENANCE_FILE = "provenance.jsonl"
# The numerical ones first: mink and daqp solve the IK, scipy interpolates the scripted paths.
LIBRARIES = (
    "mujoco", "torch", "numpy", "scipy", "mink", "daqp", "diffusers", "transformers", "accelerate"
)  # fmt: skip
# Fields whose difference between two runs makes their trials not strictly comparable.
MACHINE_FIELDS = ("cpu", "cpu_id", "torch_cpu_capability", "mujoco", "torch", "mink", "daqp")


def _git(args: list[str], cwd: Path) -> str | None:
    try:
        done = subprocess.run(
            ["git", *args], cwd=cwd, capture_output=True, text=True, timeout=10, check=True
        )
    except (OSError, subprocess.SubprocessError):
        return None  # not a checkout (an installed wheel) or no git on this machine
    return done.stdout.strip()


def _first_cpu() -> dict[str, str]:
    """The first processor's fields in /proc/cpuinfo ("model name", "cpu family", ...); empty
    where there is no such file (not Linux)."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return {}
    fields: dict[str, str] = {}
    for line in text.split("\n\n", 1)[0].splitlines():
        key, _, value = line.partition(":")
        fields[key.strip()] = value.strip()
    return fields


def cpu_model() -> str:
    """The CPU's marketing name (Linux /proc/cpuinfo; elsewhere what platform reports)."""
    return _first_cpu().get("model name") or platform.processor() or platform.machine()


def cpu_id() -> str | None:
    """Vendor, family, model and stepping from /proc/cpuinfo (None elsewhere). Cloud machines
    often name themselves only "AMD EPYC"; these numbers tell the generations apart."""
    cpu = _first_cpu()
    if "vendor_id" not in cpu:
        return None
    return "{} family {} model {} stepping {}".format(
        *(cpu.get(k) for k in ("vendor_id", "cpu family", "model", "stepping"))
    )


def _torch_cpu_capability() -> str | None:
    """The vector kernels torch dispatches to here (DEFAULT, AVX2, AVX512): another set sums a
    matrix product in another order, which is enough to move a marginal trajectory."""
    try:
        import torch

        return str(torch.backends.cpu.get_cpu_capability())
    except (ImportError, AttributeError):
        return None


def _version(name: str) -> str | None:
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return None


def provenance() -> dict[str, Any]:
    """This process's code commit (and whether the checkout had uncommitted changes), library
    versions, Python, CPU and core count."""
    import spacedex

    src = Path(spacedex.__file__).resolve().parent
    commit = _git(["rev-parse", "HEAD"], src)
    status = _git(["status", "--porcelain", "--untracked-files=no"], src) if commit else None
    return {
        "started": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
        "spacedex": spacedex.__version__,
        "commit": commit,
        "dirty": bool(status) if commit else None,
        "python": sys.version.split()[0],
        **{lib: _version(lib) for lib in LIBRARIES},
        "cpu": cpu_model(),
        "cpu_id": cpu_id(),
        "torch_cpu_capability": _torch_cpu_capability(),
        "cpu_count": os.cpu_count(),
        "platform": platform.platform(),
    }


def log_provenance(out: str | Path, **extra: Any) -> dict[str, Any]:
    """Append this process's provenance (plus ``extra``, e.g. the worker count) to ``out``."""
    rec = {**provenance(), **extra}
    append_jsonl(Path(out) / PROVENANCE_FILE, rec)
    return rec


def read_provenance(out: str | Path) -> list[dict[str, Any]]:
    """Every start of the run in ``out``, oldest first; empty for a run made before this file."""
    return read_jsonl(Path(out) / PROVENANCE_FILE)


def machine_differences(runs: dict[str, list[dict[str, Any]]]) -> list[str]:
    """One line per MACHINE_FIELDS value that differs across the runs (or within one run's
    restarts). A field a run did not record (provenance written before the field existed, or
    none at all) is left out for that run, as nothing is known of it."""
    lines = []
    for field in MACHINE_FIELDS:
        seen = {
            name: sorted({str(r[field]) for r in recs if r.get(field) is not None})
            for name, recs in runs.items()
        }
        seen = {name: vs for name, vs in seen.items() if vs}
        values = {v for vs in seen.values() for v in vs}
        if len(values) > 1:
            where = "; ".join(f"{name}: {', '.join(vs)}" for name, vs in seen.items())
            lines.append(f"{field} differs ({where})")
    return lines
