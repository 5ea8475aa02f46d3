"""Who blocks whom: a dependency graph over objects and its removal order (stdlib graphlib).

Nodes are objects; an edge ``blocker -> blocked`` says the blocker must be moved first. Only
objects with a path to the target are kept: clutter elsewhere on the shelf is no sub-task.
"""

from __future__ import annotations

import dataclasses
import graphlib
from collections.abc import Callable, Iterable

from spacedex.perception.answers import ViewAnswer
from spacedex.perception.errors import PlannerError


@dataclasses.dataclass(frozen=True)
class Dependency:
    blocker: str
    blocked: str
    relation: str
    views: tuple[str, ...]  # which views reported it


@dataclasses.dataclass(frozen=True)
class DependencyGraph:
    target: str
    edges: tuple[Dependency, ...] = ()

    @property
    def nodes(self) -> tuple[str, ...]:
        seen = {self.target: None}
        for e in self.edges:
            seen.setdefault(e.blocker, None)
            seen.setdefault(e.blocked, None)
        return tuple(seen)

    @property
    def blockers(self) -> tuple[str, ...]:
        return tuple(n for n in self.nodes if n != self.target)

    def blocked_by(self, name: str) -> tuple[str, ...]:
        return tuple(e.blocker for e in self.edges if e.blocked == name)

    def blocks(self, name: str) -> tuple[str, ...]:
        return tuple(e.blocked for e in self.edges if e.blocker == name)

    def order(self) -> tuple[str, ...]:
        """Every node, blockers before what they block, target last; a cycle is a PlannerError."""
        ts = graphlib.TopologicalSorter({n: self.blocked_by(n) for n in self.nodes})
        try:
            return tuple(ts.static_order())
        except graphlib.CycleError as e:
            cycle = " -> ".join(e.args[1])
            raise PlannerError(
                f"the blockers of {self.target!r} form a cycle ({cycle} blocks each other in a "
                "loop), so no removal order exists; check the views' blocked_by answers"
            ) from e

    def to_dict(self) -> dict:
        return {"target": self.target, "edges": [dataclasses.asdict(e) for e in self.edges]}


def build_graph(
    target: str,
    reports: Iterable[tuple[str, ViewAnswer]],
    canonical: Callable[[str, str], str],
) -> DependencyGraph:
    """Graph from ``(default_blocked, answer)`` pairs.

    A blocker with no ``blocks`` blocks ``default_blocked``: the target for the target query, the
    blocker being located for a follow-up query. ``canonical(name, where)`` maps names a model
    wrote onto scene names (or raises PlannerError naming ``where`` it came from).
    """
    found: dict[tuple[str, str], tuple[str, list[str]]] = {}
    for default, answer in reports:
        for b in answer.blockers:
            where = f"view {answer.view!r}"
            blocker = canonical(b.name, where)
            blocked = canonical(b.blocks, where) if b.blocks else default
            if blocked == canonical(answer.target or default, where):
                blocked = default
            rel, views = found.setdefault((blocker, blocked), (b.relation, []))
            if answer.view not in views:
                views.append(answer.view)
    edges = [Dependency(a, b, rel, tuple(vs)) for (a, b), (rel, vs) in found.items()]
    # Keep what leads into the target (self-loops stay too: order() reports them as a cycle).
    keep, frontier = {target}, [target]
    while frontier:
        node = frontier.pop()
        for e in edges:
            if e.blocked == node and e.blocker not in keep:
                keep.add(e.blocker)
                frontier.append(e.blocker)
    return DependencyGraph(target, tuple(e for e in edges if e.blocked in keep))
