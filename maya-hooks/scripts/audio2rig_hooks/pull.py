"""Pull (import): a result's keys onto the scene's controllers, namespace aware, in one undo step,
either replacing the keys in the result's frame range (the animator's keys outside it are left as
they were) or onto a new animation layer (override or additive) whose weight is keyed to the
range, so the base animation shows outside it. Controllers that cannot take keys (missing,
locked, driven, not keyable) are found and reported before anything changes. Each pull is recorded
with the scene (which key file, model, settings, when), so a newer version can be applied again.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from typing import Any, Sequence

from . import formats
from .curves import Key, retime
from .dcc import Scene
from .errors import HookError, MappingError
from .formats import KeyFile
from .layout import Layout, find_results, result_versions, split_result_version
from .names import ChannelMap, map_channels

REPLACE = "replace"
LAYER = "layer"
OVERRIDE = "override"
ADDITIVE = "additive"
# The scene metadata key the pulls are recorded under (a JSON list, newest last).
PULLS_KEY = "audio2rig_pulls"
MAX_RECORDS = 50


@dataclass
class PullOptions:
    namespace: str | None = None
    mode: str = REPLACE
    layer_name: str = "audio2rig"
    # Layer mode: an override layer (its keys are the values) or an additive one (its keys add
    # onto the base animation: the result's values minus each controller's rest value).
    layer_kind: str = OVERRIDE
    # Layer mode: frames over which the layer's weight blends in before the range and out after.
    blend: float = 4.0
    # Only the channels of these face parts (the key file's `part`); None: all.
    parts: Sequence[str] | None = None
    # Added to every key frame.
    frame_offset: float = 0.0
    # When set, the file's start frame lands on this frame (the sound's start frame: a result's
    # frames count from the start of its WAV); replaces frame_offset.
    align_to: float | None = None
    # Set the channels that can be set and report the rest (missing, ambiguous, locked,
    # driven); otherwise refuse the whole pull before anything changes.
    allow_missing: bool = False


@dataclass
class PullPlan:
    """What a pull will set: keys per scene plug (on the scene's frame axis and fps)."""

    mapping: ChannelMap
    curves: dict[str, list[Key]]
    start: int
    end: int
    notes: list[str] = field(default_factory=list)
    # Plugs that cannot take keys, by file channel, with the reason (not in `curves`).
    blocked: dict[str, str] = field(default_factory=dict)
    # File channels left out because their face part was not chosen.
    other_parts: list[str] = field(default_factory=list)

    def problems(self) -> list[str]:
        """Everything the pull will not set, and why."""
        return self.mapping.problems() + [f"{c}: {why}" for c, why in self.blocked.items()]


@dataclass
class PullReport:
    plan: PullPlan
    layer: str | None
    notes: list[str] = field(default_factory=list)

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
        lines += [f"  not set: {p}" for p in self.plan.problems()]
        if self.plan.other_parts:
            lines.append(
                f"  not set: {len(self.plan.other_parts)} channels of face parts not chosen"
            )
        lines += [f"  note: {n}" for n in self.plan.notes + self.notes]
        return "\n".join(lines)


def plan(
    keys: KeyFile, scene_plugs: Sequence[str], scene_fps: float, opts: PullOptions
) -> PullPlan:
    """Maps the file's channels (of the chosen face parts) onto the scene and moves its keys onto
    the scene's frame axis. Channels that do not map are recorded in the plan's mapping."""
    if opts.mode not in (REPLACE, LAYER):
        raise HookError(f"unknown pull mode {opts.mode!r} (use {REPLACE!r} or {LAYER!r})")
    if opts.layer_kind not in (OVERRIDE, ADDITIVE):
        raise HookError(
            f"unknown layer kind {opts.layer_kind!r} (use {OVERRIDE!r} or {ADDITIVE!r})"
        )
    chosen = [c for c in keys.channels if opts.parts is None or c.part in opts.parts]
    other = [c.name for c in keys.channels if c not in chosen]
    if not chosen:
        parts = sorted({c.part for c in keys.channels})
        raise HookError(
            f"the key file has no channels of the face parts {', '.join(opts.parts or [])} "
            f"(it has {', '.join(parts)})"
        )
    mapping = map_channels([c.name for c in chosen], scene_plugs, opts.namespace)
    if not mapping.found:
        raise HookError(
            "none of the file's channels maps onto the scene:\n  " + "\n  ".join(mapping.problems())
        )
    # The daemon's notes first (keys made in a cast's default manner, say), then the pull's own.
    notes = list(keys.notes)
    scale = scene_fps / keys.fps
    if abs(scale - 1.0) > 1e-9:
        notes.append(f"retimed from {keys.fps:g} to {scene_fps:g} fps (same seconds)")
    offset = opts.frame_offset
    if opts.align_to is not None:
        offset = opts.align_to - keys.start_frame * scale
    curves = {}
    for channel in chosen:
        plug = mapping.found.get(channel.name)
        if plug is None:
            continue
        moved = retime(channel.keys, keys.fps, scene_fps)
        curves[plug] = [Key(k.frame + offset, k.value, k.in_slope, k.out_slope) for k in moved]
    start = round(keys.start_frame * scale + offset)
    end = round(keys.end_frame * scale + offset)
    return PullPlan(mapping, curves, start, end, notes, other_parts=other)


def check(scene: Scene, p: PullPlan, opts: PullOptions) -> PullPlan:
    """Asks the scene which planned plugs cannot take keys; they leave the plan. Unless
    `allow_missing`, any problem (with the mapping's) refuses the pull here, before any change,
    listing them all at once."""
    blocked = scene.plug_problems(list(p.curves))
    by_plug = {plug: c for c, plug in p.mapping.found.items()}
    for plug, why in blocked.items():
        p.blocked[by_plug.get(plug, plug)] = why
        p.curves.pop(plug, None)
    if p.problems() and not opts.allow_missing:
        raise MappingError("channels that cannot be set:\n  " + "\n  ".join(p.problems()))
    if not p.curves:
        raise HookError("none of the file's channels can be set:\n  " + "\n  ".join(p.problems()))
    return p


def apply(scene: Scene, p: PullPlan, opts: PullOptions) -> PullReport:
    """Sets the plan's keys in one undo chunk (a failure part-way is undone with one undo)."""
    layer = None
    notes: list[str] = []
    additive = opts.mode == LAYER and opts.layer_kind == ADDITIVE
    with scene.undo_chunk("audio2rig pull"):
        if opts.mode == LAYER:
            layer = scene.create_layer(
                opts.layer_name, list(p.curves), p.start, p.end, additive, opts.blend
            )
        for plug, ks in p.curves.items():
            if additive:
                rest = scene.rest_value(plug)
                ks = [Key(k.frame, k.value - rest, k.in_slope, k.out_slope) for k in ks]
            notes += scene.set_keys(plug, ks, p.start, p.end, layer) or []
    scene.redraw()
    return PullReport(p, layer, notes)


def pull(scene: Scene, keys: KeyFile, opts: PullOptions, source: str | None = None) -> PullReport:
    """Maps, plans, checks and applies a key file in one go, and records it with the scene
    (`source`: the key file's path)."""
    candidates = scene.candidate_plugs([c.name for c in keys.channels])
    p = check(scene, plan(keys, candidates, scene.fps(), opts), opts)
    report = apply(scene, p, opts)
    record_pull(scene, keys, opts, report, source)
    return report


# --- provenance ---------------------------------------------------------------------------------


def result_name(path: str) -> tuple[str, int | None]:
    """`.../line1.v003.keys.json` -> (`line1`, 3); `.../line1.keys.json` -> (`line1`, None)."""
    stem = os.path.basename(path)
    for suffix in (".keys.json", ".json"):
        if stem.endswith(suffix):
            stem = stem[: -len(suffix)]
            break
    split = split_result_version(stem)
    return split if split is not None else (stem, None)


def pull_records(scene: Scene) -> list[dict[str, Any]]:
    """The pulls recorded with the scene, oldest first."""
    raw = scene.read_metadata(PULLS_KEY)
    if not raw:
        return []
    try:
        records = json.loads(raw)
    except ValueError:
        try:
            # Maya's fileInfo may hand back its string escaped.
            records = json.loads(raw.encode("utf-8").decode("unicode_escape"))
        except ValueError:
            return []
    return [r for r in records if isinstance(r, dict)] if isinstance(records, list) else []


def record_pull(
    scene: Scene,
    keys: KeyFile,
    opts: PullOptions,
    report: PullReport,
    source: str | None,
    applied_at: str | None = None,
) -> dict[str, Any]:
    """Records what a pull applied: the key file (path, name, version), the model, the settings,
    when, and how (mode, layer, parts, frames)."""
    from .publish import utc_now

    name, version = result_name(source) if source else (None, None)
    record = {
        "key_file": os.path.abspath(source) if source else None,
        "name": name,
        "result_version": keys.result_version if keys.result_version is not None else version,
        "character": keys.character,
        "model": {"id": keys.model_id, "version": keys.model_version},
        "audio_sha256": keys.audio_sha256,
        "settings": keys.settings,
        "applied_at": applied_at or utc_now(),
        "namespace": opts.namespace,
        "mode": opts.mode,
        "layer": report.layer,
        "layer_kind": opts.layer_kind if opts.mode == LAYER else None,
        "parts": list(opts.parts) if opts.parts is not None else None,
        "frames": [report.plan.start, report.plan.end],
        "channels": len(report.plan.curves),
    }
    records = [*pull_records(scene), record][-MAX_RECORDS:]
    scene.write_metadata(PULLS_KEY, json.dumps(records, sort_keys=True))
    return record


def newer_version(record: dict[str, Any]) -> tuple[int, str] | None:
    """A version of the record's result newer than the one it applied: (version, path)."""
    path, name = record.get("key_file"), record.get("name")
    if not path or not name:
        return None
    versions = result_versions(os.path.dirname(path), name)
    if not versions:
        return None
    newest = max(versions)
    applied = record.get("result_version") or 0
    return (newest, versions[newest]) if newest > applied else None


def reapply(scene: Scene, record: dict[str, Any], path: str) -> PullReport:
    """Pulls `path` (a newer version of the record's result) the way the record's pull was
    made; the alignment keeps the result's own frames (its start is the sound's offset)."""
    opts = PullOptions(
        namespace=record.get("namespace"),
        mode=record.get("mode") or REPLACE,
        layer_kind=record.get("layer_kind") or OVERRIDE,
        parts=record.get("parts"),
        allow_missing=True,
    )
    kf = formats.read_keys(path)
    frames = record.get("frames")
    if frames:
        # Where the applied version started, the newer one starts too.
        opts.align_to = float(frames[0])
    return pull(scene, kf, opts, source=path)


def latest_result(layout: Layout, seq: str, shot: str, client: Any = None) -> KeyFile:
    """The newest result of the shot (see `latest_result_path`)."""
    return formats.read_keys(latest_result_path(layout, seq, shot, client))


def latest_result_path(layout: Layout, seq: str, shot: str, client: Any = None) -> str:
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
    return newest.keys_path


def _error_text(path: str) -> str:
    try:
        with open(path, encoding="utf-8") as f:
            doc = json.load(f)
        return str(doc.get("error") or doc.get("message") or doc)
    except (OSError, ValueError) as e:
        return f"(cannot read {path}: {e})"
