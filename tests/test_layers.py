"""The package's layers, checked on the source: no module imports a higher layer, at any level
(top of the file or inside a function), and no two modules import each other in a circle.

Layers, lowest first (a module may import its own layer and those below):

    0  sim                      the MuJoCo world
    1  data                     datasets on disk
    2  expert, perception       the scripted expert; the planner, masks and goal geometry
    3  policy                   the learned controller
    4  agent, robot_interface   the hierarchical agent and its robot boundary
    5  evaluation, demo         trial sets, the harness, reports; the demo
    6  cli, train, reproduce, rundiff   commands

The other top-level modules (checkpoints, config, errors, hub, io, log, outputs, provenance, workers,
detectors, devices, scripted_paths and the package itself) are utilities: usable at or above the highest layer of
what they themselves import, computed here (scripted_paths imports expert.ik, so its layer is 2).
Imports under ``if TYPE_CHECKING:`` are annotations only and are not counted.

KNOWN holds the violations that were there when the test was written, each with why; a new
one fails. Fix one and remove it from KNOWN (the test also fails on a stale entry).
"""

from __future__ import annotations

import ast
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src" / "spacedex"

LAYERS = {
    "sim": 0,
    "data": 1,
    "expert": 2,
    "perception": 2,
    "policy": 3,
    "agent": 4,
    "robot_interface": 4,
    "evaluation": 5,
    "demo": 5,
    "cli": 6,
    "train": 6,
    "train_config": 6,
    "training_setup": 6,
    "run_state": 6,
    "reproduce": 6,
    "rundiff": 6,
}
UTILITIES = {
    "",  # the package's __init__
    "checkpoints",
    "config",
    "errors",
    "hub",
    "io",
    "log",
    "outputs",
    "provenance",
    "workers",
    "ray_backend",
    "detectors",
    "devices",
    "scripted_paths",
}

# (importer module, imported top-level package) -> why it is allowed for now. Keyed by the
# package imported, not its module, so that reorganising inside that package keeps the entry.
KNOWN = {
    ("spacedex.data.goals", "spacedex.perception"): "goal vectors are perception.goal's "
    "geometry; goals.py belongs in perception, but train, policy.state and dagger import it here",
    ("spacedex.data.info", "spacedex.expert"): "dataset-info reads the collection log "
    "(LOG_NAME, read_settings), which expert/collect.py owns",
    ("spacedex.data.sequence", "spacedex.policy"): "images are resized by the policy's own "
    "resize (policy.vision.resize_uint8) so cached frames match what the policy sees",
    ("spacedex.data.stats", "spacedex.policy"): "action statistics in the policy's site frame "
    "(policy.site_frame.SiteFrame)",
    ("spacedex.expert.real_removal", "spacedex.agent"): "remove_for_real drops blockers "
    "where the agent's AgentConfig.aside_release says",
    ("spacedex.expert.dagger", "spacedex.agent"): "agent.takes_seed, to call a policy as the "
    "agent does",
    ("spacedex.expert.dagger", "spacedex.evaluation"): "DAgger loads the policy it corrects "
    "with evaluation.policies (load_eval_policy, checkpoint_dir)",
    ("spacedex.policy.export", "spacedex.evaluation"): "export writes and checks agent.json "
    "with evaluation.policies' helpers",
    ("spacedex.sim.env", "spacedex.perception"): "the env hands out perception.goal.HeadCamera "
    "and the sim back-end's perception.scene_truth (docs/CONTRACTS.md)",
    ("spacedex.evaluation.ablate", "spacedex.train"): "ablate checks reused training runs with "
    "train.resume_differences and trains the variants",
}
# Circles of imports (as sorted module lists) allowed for now, with why.
KNOWN_CIRCLES = {
    ("spacedex.io", "spacedex.outputs"): "atomic_directory checks replaceability with outputs; "
    "claim_directory writes its marker with io",
}


def _modules() -> dict[str, Path]:
    out = {}
    for path in SRC.rglob("*.py"):
        parts = list(path.relative_to(SRC.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


MODULES = _modules()


def _resolve(name: str) -> str | None:
    """The module a dotted name lives in (``spacedex.x.y.NAME`` -> ``spacedex.x.y``)."""
    while name and name not in MODULES:
        name = name.rpartition(".")[0]
    return name or None


def _type_checking(node: ast.AST) -> bool:
    test = getattr(node, "test", None)
    return isinstance(node, ast.If) and (
        (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING")
        or (isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")
    )


def _walk(node: ast.AST):
    """Every node, but not the body of ``if TYPE_CHECKING:`` (annotations only, never run)."""
    yield node
    for child in ast.iter_child_nodes(node):
        if _type_checking(child):
            for sub in (child.test, *child.orelse):
                yield from _walk(sub)
        else:
            yield from _walk(child)


def imports_of(module: str) -> set[str]:
    """Every spacedex module ``module`` imports, anywhere in its file (functions included)."""
    path = MODULES[module]
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found: set[str] = set()
    for node in _walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative: climb from this module's package
                up = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                base = ".".join(up + ([base] if base else []))
            # "from pkg import mod" imports the module; "from mod import name" the module.
            names = [f"{base}.{a.name}" if f"{base}.{a.name}" in MODULES else base for a in node.names]  # fmt: skip
        else:
            continue
        for name in names:
            if name.split(".")[0] == "spacedex" and (target := _resolve(name)) not in (
                None,
                module,
            ):
                found.add(target)  # fmt: skip
    return found


GRAPH = {m: imports_of(m) for m in MODULES}


def _top(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


def _utility_layers() -> dict[str, int]:
    """Each utility's layer: the highest of what it imports (through other utilities too)."""
    layer = dict.fromkeys(UTILITIES, 0)
    for _ in UTILITIES:  # enough rounds for any chain of utilities
        for m, targets in GRAPH.items():
            if _top(m) in UTILITIES:
                for t in targets:
                    got = LAYERS.get(_top(t), layer.get(_top(t), 0))
                    layer[_top(m)] = max(layer[_top(m)], got)
    return layer


def layer_of(module: str) -> int:
    top = _top(module)
    if top in LAYERS:
        return LAYERS[top]
    assert top in UTILITIES, f"{module}: give its top-level name a layer in tests/test_layers.py"
    return _utility_layers()[top]


def upward_imports() -> set[tuple[str, str]]:
    """(importer, imported) pairs where the imported module is of a higher layer."""
    bad = set()
    for m, targets in GRAPH.items():
        if _top(m) in UTILITIES:
            continue  # a utility's layer is what it imports: never above itself
        bad |= {(m, t) for t in targets if layer_of(t) > layer_of(m)}
    return bad


def _package(module: str) -> str:
    return ".".join(module.split(".")[:2])


def circles() -> set[tuple[str, ...]]:
    """The strongly connected groups of two or more modules (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    found: set[tuple[str, ...]] = set()

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in GRAPH[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            group = [stack.pop()]
            while group[-1] != v:
                group.append(stack.pop())
            if len(group) > 1:
                found.add(tuple(sorted(group)))

    for v in sorted(GRAPH):
        if v not in index:
            visit(v)
    return found


def test_every_module_has_a_layer():
    unknown = {_top(m) for m in MODULES} - set(LAYERS) - UTILITIES
    assert not unknown, f"give these top-level modules a layer in tests/test_layers.py: {unknown}"


def test_no_module_imports_a_higher_layer():
    bad = {(a, _package(b)) for a, b in upward_imports()}
    new = sorted(bad - set(KNOWN))
    assert not new, "imports of a higher layer (move the shared piece down):\n" + "\n".join(
        f"  {a} (layer {layer_of(a)}) imports {b} (layer {layer_of(b)})"
        for a, b in sorted(p for p in upward_imports() if (p[0], _package(p[1])) in new)
    )
    stale = sorted(set(KNOWN) - bad)
    assert not stale, f"no longer imported; remove from KNOWN: {stale}"


def test_no_import_circles():
    found = circles()
    new = sorted(found - set(KNOWN_CIRCLES))
    assert not new, f"modules importing each other (move the shared piece out): {new}"
    stale = sorted(set(KNOWN_CIRCLES) - found)
    assert not stale, f"no longer a circle; remove from KNOWN_CIRCLES: {stale}"


def test_the_checker_sees_imports_inside_functions():
    assert "spacedex.evaluation.runner" in GRAPH["spacedex.evaluation.pooled"]
    assert "spacedex.agent" in GRAPH["spacedex.expert.real_removal"]  # only inside functions
    assert layer_of("spacedex.scripted_paths") == 2 and layer_of("spacedex.errors") == 0
