"""Pull (import): a result's keys onto the scene's controllers, namespace aware, in one undo step,
either replacing the keys in the result's frame range or onto a new animation layer."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Any, Sequence

from . import formats
from .curves import Key, retime
from .dcc import Scene
from .errors import HookError
from .formats import KeyFile
from .layout import Layout, find_results
from .names import ChannelMap, map_channels

REPLACE = "replace"
LAYER = "layer"


@dataclass
class PullOptions:
    namespace: str | None = None
    mode: str = REPLACE
    layer_name: str = "audio2rig"
    # Added to every key frame.
    frame_offset: float = 0.0
    # When set, the file's start frame lands on this frame (the sound's start frame: a result's
    # frames count from the start of its WAV); replaces frame_offset.
    align_to: float | None = None
    # Set the channels that map and report the rest; otherwise refuse the whole pull.
    allow_missing: bool = False


@dataclass
class PullPlan:
    """What a pull will set: keys per scene plug (on the scene's frame axis and fps)."""

    mapping: ChannelMap
    curves: dict[str, list[Key]]
    start: int
    end: int
    notes: list[str] = field(default_factory=list)


@dataclass
class PullReport:
    plan: PullPlan
    layer: str | None

    @property
    def missing(self) -> list[str]:
        return self.plan.mapping.missing

    def summary(self) -> str:
        keys = sum(len(k) for k in self.plan.curves.values())
        where = f" on layer {self.layer}" if self.layer else ""
        lines = [
            f"set {keys} keys on {len(self.plan.curves)} channels{where}, frames "
            f"{self.plan.start}..{self.plan.end}"
        ]
        lines += [f"  not set: {p}" for p in self.plan.mapping.problems()]
        lines += [f"  note: {n}" for n in self.plan.notes]
        return "\n".join(lines)


def plan(
    keys: KeyFile, scene_plugs: Sequence[str], scene_fps: float, opts: PullOptions
) -> PullPlan:
    """Maps the file's channels onto the scene and moves its keys onto the scene's frame axis."""
    if opts.mode not in (REPLACE, LAYER):
        raise HookError(f"unknown pull mode {opts.mode!r} (use {REPLACE!r} or {LAYER!r})")
    mapping = map_channels([c.name for c in keys.channels], scene_plugs, opts.namespace)
    if not opts.allow_missing:
        mapping.require_complete()
    if not mapping.found:
        raise HookError(
            "none of the file's channels maps onto the scene:\n  " + "\n  ".join(mapping.problems())
        )
    notes = []
    scale = scene_fps / keys.fps
    if abs(scale - 1.0) > 1e-9:
        notes.append(f"retimed from {keys.fps:g} to {scene_fps:g} fps (same seconds)")
    offset = opts.frame_offset
    if opts.align_to is not None:
        offset = opts.align_to - keys.start_frame * scale
    curves = {}
    for channel in keys.channels:
        plug = mapping.found.get(channel.name)
        if plug is None:
            continue
        moved = retime(channel.keys, keys.fps, scene_fps)
        curves[plug] = [Key(k.frame + offset, k.value, k.in_slope, k.out_slope) for k in moved]
    start = round(keys.start_frame * scale + offset)
    end = round(keys.end_frame * scale + offset)
    return PullPlan(mapping, curves, start, end, notes)


def apply(scene: Scene, p: PullPlan, opts: PullOptions) -> PullReport:
    """Sets the plan's keys in one undo chunk (a failure part-way is undone with one undo)."""
    layer = None
    with scene.undo_chunk("audio2rig pull"):
        if opts.mode == LAYER:
            layer = scene.create_layer(opts.layer_name, list(p.curves))
        for plug, ks in p.curves.items():
            scene.set_keys(plug, ks, p.start, p.end, layer)
    scene.redraw()
    return PullReport(p, layer)


def pull(scene: Scene, keys: KeyFile, opts: PullOptions) -> PullReport:
    """Maps, plans and applies a key file in one go."""
    candidates = scene.candidate_plugs([c.name for c in keys.channels])
    return apply(scene, plan(keys, candidates, scene.fps(), opts), opts)


def latest_result(layout: Layout, seq: str, shot: str, client: Any = None) -> KeyFile:
    """The newest result of the shot: from its results folder, else (when this machine does not
    see it) from the daemon's API (`client`, a `preview.DaemonClient`). A newest drop that failed
    raises its error."""
    results = find_results(layout, seq, shot)
    where = layout.result_dir(seq, shot)
    if not results and client is not None:
        results = client.results(seq, shot)
        where = f"{where} or {client.base_url}"
    if not results:
        raise HookError(f"no results for {seq}/{shot} in {where}")
    newest = results[0]
    if newest.error_path:
        raise HookError(f"{newest.name} failed: {_error_text(newest.error_path)}")
    assert newest.keys_path is not None
    return formats.read_keys(newest.keys_path)


def _error_text(path: str) -> str:
    try:
        with open(path, encoding="utf-8") as f:
            doc = json.load(f)
        return str(doc.get("error") or doc.get("message") or doc)
    except (OSError, ValueError) as e:
        return f"(cannot read {path}: {e})"
