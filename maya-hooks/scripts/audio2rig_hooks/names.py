"""Channel names and the scene's: files name channels `node.attribute` without namespace
(`jaw_ctrl.translateY`); scenes have `|rig|shirley:jaw_ctrl.translateY`. This maps both ways,
namespace aware, and lists what does not map instead of skipping it.
"""

from __future__ import annotations

import fnmatch
from dataclasses import dataclass, field
from typing import Iterable, Sequence

from .errors import MappingError


def short_node(node: str) -> str:
    """The node without DAG path: `|rig|ns:jaw_ctrl` -> `ns:jaw_ctrl`."""
    return node.rsplit("|", 1)[-1]


def split_namespace(node: str) -> tuple[str, str]:
    """`|rig|a:b:jaw_ctrl` -> (`a:b`, `jaw_ctrl`); no namespace gives ``."""
    ns, _, bare = short_node(node).rpartition(":")
    return ns, bare


def split_plug(plug: str) -> tuple[str, str]:
    """`ns:jaw_ctrl.translateY` -> (`ns:jaw_ctrl`, `translateY`). Attributes may contain dots
    (`translate.translateY`); nodes may not, so the first dot after the DAG path splits."""
    path, sep, tail = plug.rpartition("|")
    node, dot, attr = tail.partition(".")
    if not dot or not node or not attr:
        raise MappingError(f"{plug!r} is not a node.attribute plug")
    return path + sep + node, attr


def channel_name(plug: str) -> str:
    """The file's name for a scene plug: DAG path and namespace removed."""
    node, attr = split_plug(plug)
    return f"{split_namespace(node)[1]}.{attr}"


def normalise_namespace(namespace: str | None) -> str | None:
    """`:shirley:` and `shirley` are the same namespace; empty means the root namespace."""
    if namespace is None:
        return None
    return namespace.strip(":")


@dataclass
class ChannelMap:
    """Where each file channel goes in the scene. `missing` and `ambiguous` are never dropped
    silently: callers report them (and `require_complete` refuses them)."""

    found: dict[str, str] = field(default_factory=dict)
    missing: list[str] = field(default_factory=list)
    ambiguous: dict[str, list[str]] = field(default_factory=dict)

    @property
    def complete(self) -> bool:
        return not self.missing and not self.ambiguous

    def problems(self) -> list[str]:
        out = [f"{c}: no such controller in the scene" for c in self.missing]
        out += [
            f"{c}: matches {len(p)} controllers ({', '.join(p)}); choose a namespace"
            for c, p in self.ambiguous.items()
        ]
        return out

    def require_complete(self) -> None:
        if not self.complete:
            raise MappingError(
                "channels that do not map onto the scene:\n  " + "\n  ".join(self.problems())
            )


def map_channels(
    channels: Iterable[str], scene_plugs: Iterable[str], namespace: str | None = None
) -> ChannelMap:
    """Maps file channels onto scene plugs by node name without namespace and attribute.

    `namespace` picks the character's namespace (`shirley`, nested `shot:shirley`, `` for the
    root namespace). Without one, a channel matching plugs in several namespaces is ambiguous."""
    ns = normalise_namespace(namespace)
    index: dict[str, list[str]] = {}
    for plug in scene_plugs:
        try:
            node, attr = split_plug(plug)
        except MappingError:
            continue
        plug_ns, bare = split_namespace(node)
        if ns is not None and plug_ns != ns:
            continue
        index.setdefault(f"{bare}.{attr}", []).append(plug)
    result = ChannelMap()
    for c in channels:
        hits = index.get(c, [])
        if not hits:
            result.missing.append(c)
        elif len(hits) > 1:
            result.ambiguous[c] = sorted(hits)
        else:
            result.found[c] = hits[0]
    return result


def channels_for_plugs(plugs: Sequence[str]) -> dict[str, str]:
    """File channel name for each scene plug; two plugs that would share a name (the same rig in
    two namespaces) are refused, since the file could not tell them apart."""
    out: dict[str, str] = {}
    for plug in plugs:
        name = channel_name(plug)
        if name in out and out[name] != plug:
            raise MappingError(
                f"{out[name]} and {plug} both publish as {name}: select one character "
                "(one namespace) at a time"
            )
        out[name] = plug
    return out


def select_nodes(
    nodes: Iterable[str],
    patterns: Sequence[str] = (),
    namespace: str | None = None,
) -> list[str]:
    """The controllers among `nodes`: those in `namespace` (if given) whose name without
    namespace matches any of `patterns` (fnmatch, e.g. `*_ctrl`; all when none), in order."""
    ns = normalise_namespace(namespace)
    out = []
    for node in nodes:
        node_ns, bare = split_namespace(node)
        if ns is not None and node_ns != ns:
            continue
        if patterns and not any(fnmatch.fnmatchcase(bare, p) for p in patterns):
            continue
        if node not in out:
            out.append(node)
    return out
