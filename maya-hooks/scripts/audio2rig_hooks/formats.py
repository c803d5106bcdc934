"""The JSON formats (a contract: docs/design.md, "Data formats"; docs/formats.md documents every
field), read and written as the Rust side does: `audio2rig-anim`, `audio2rig-publish`,
`audio2rig-keys` and the `audio2rig-settings` sidecar.

Readers check `format` and `version` first, ignore unknown fields, refuse non-finite numbers and
name the file and the JSON path of a bad field. Writers validate first, write nothing when the
value is invalid, and write atomically (temp file in the same folder, fsync, rename, fsync of the
folder), so a reader never sees half a file.
"""

from __future__ import annotations

import contextlib
import hashlib
import itertools
import json
import math
import os
import re
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Mapping, Sequence

from .curves import Key
from .errors import FormatError

ANIM_FORMAT = "audio2rig-anim"
PUBLISH_FORMAT = "audio2rig-publish"
KEYS_FORMAT = "audio2rig-keys"
SETTINGS_FORMAT = "audio2rig-settings"
VERSION = 1
# A key file's notes, bounded as the daemon bounds them.
MAX_NOTES = 32
MAX_NOTE_CHARS = 1000
_KNOWN = (ANIM_FORMAT, PUBLISH_FORMAT, KEYS_FORMAT, SETTINGS_FORMAT)
# The optional `units` and `curve_types` fields (docs/formats.md): Maya's names.
LINEAR_UNITS = ("mm", "cm", "m", "km", "in", "ft", "yd", "mi")
ANGULAR_UNITS = ("deg", "rad")
CURVE_TYPES = ("animCurveTL", "animCurveTA", "animCurveTU")


# --- the documents ------------------------------------------------------------------------------


@dataclass
class AnimChannel:
    """One controller curve: the animator's keys, the value at every frame, or both."""

    name: str
    keys: list[Key] = field(default_factory=list)
    samples: list[float] = field(default_factory=list)


@dataclass
class Anim:
    """`anim.json`: the animation of one shot; `samples[0]` is at `start_frame`."""

    fps: float
    start_frame: int
    end_frame: int
    channels: list[AnimChannel]
    # The DCC's UI units, {"linear": "cm", "angular": "deg"}, and each channel's Maya curve type
    # (both optional: absent in older files).
    units: dict[str, str] | None = None
    curve_types: dict[str, str] = field(default_factory=dict)

    @property
    def frame_count(self) -> int:
        return max(0, self.end_frame - self.start_frame + 1)

    def channel(self, name: str) -> AnimChannel | None:
        return next((c for c in self.channels if c.name == name), None)


@dataclass
class Publish:
    """`publish.json`: one published version of a shot's animation, written last."""

    character: str
    seq: str
    shot: str
    publish_version: int
    anim: str
    audio: str | None
    audio_start_frame: float
    emotion: dict[str, float]
    files: dict[str, str]
    published_at: str
    # How the shot was animated, where the character's animators differ (docs/character.md,
    # "Manners"); None: the cast's default.
    manner: str | None = None


@dataclass
class KeyChannel:
    name: str
    part: str
    keys: list[Key]


@dataclass
class KeyFile:
    """`<name>.keys.json`: the result of inference for one WAV."""

    fps: float
    start_frame: int
    end_frame: int
    character: str
    model_id: str
    model_version: int
    audio_sha256: str
    channels: list[KeyChannel]
    settings: dict[str, Any] = field(default_factory=dict)
    # Optional fields: the units and curve types of the character's publishes, the model's
    # emotion names, and the NNN of `<name>.vNNN.keys.json` the daemon wrote it as.
    units: dict[str, str] | None = None
    curve_types: dict[str, str] = field(default_factory=dict)
    emotions: list[str] = field(default_factory=list)
    result_version: int | None = None
    # What the animator should know before using the keys (a manner left to the cast's
    # default, say): the pull prints them.
    notes: list[str] = field(default_factory=list)

    def channel(self, name: str) -> KeyChannel | None:
        return next((c for c in self.channels if c.name == name), None)


# --- reading ------------------------------------------------------------------------------------


def _reject_constant(word: str) -> float:
    raise ValueError(f"{word} is not a number JSON allows")


def _load(data: bytes | str, name: str, fmt: str) -> dict[str, Any]:
    """Parses JSON and checks the envelope (`format`, `version`) before anything else."""
    try:
        text = data.decode("utf-8") if isinstance(data, bytes) else data
        doc = json.loads(text, parse_constant=_reject_constant)
    except (UnicodeDecodeError, ValueError) as e:
        raise FormatError(name, f"not valid JSON: {e}") from None
    if not isinstance(doc, dict):
        raise FormatError(name, f"not an {fmt} file: expected a JSON object")
    found = doc.get("format")
    if found is None:
        raise FormatError(name, f'missing "format" (expected "{fmt}")')
    if found != fmt:
        if found in _KNOWN:
            raise FormatError(name, f"this is an {found} file, expected {fmt}")
        raise FormatError(name, f'"format" is {json.dumps(found)}, expected "{fmt}"')
    version = doc.get("version")
    if version is None:
        raise FormatError(name, f'missing "version" (this audio2rig reads {fmt} version {VERSION})')
    if isinstance(version, int) and not isinstance(version, bool) and version > VERSION:
        raise FormatError(
            name,
            f"{fmt} version {version} was written by a newer audio2rig (this one reads version "
            f"{VERSION}); upgrade the audio2rig hooks",
        )
    if version != VERSION or isinstance(version, bool):
        raise FormatError(name, f'"version" is {json.dumps(version)}, expected {VERSION}')
    return doc


class _Fields:
    """Typed access to a JSON object that names the file and the JSON path of a bad field."""

    def __init__(self, name: str, obj: Any, path: str) -> None:
        self.name = name
        self.path = path
        if not isinstance(obj, dict):
            self.fail(f"expected an object, got {_kind(obj)}")
        self.obj: dict[str, Any] = obj

    def fail(self, reason: str, key: str | None = None) -> None:
        where = self.path if key is None else _join(self.path, key)
        raise FormatError(self.name, f"{where}: {reason}" if where else reason)

    def has(self, key: str) -> bool:
        return self.obj.get(key) is not None

    def raw(self, key: str) -> Any:
        if key not in self.obj:
            self.fail(f"missing field `{key}`")
        return self.obj[key]

    def number(self, key: str) -> float:
        return _number(self.raw(key), lambda r: self.fail(r, key))

    def integer(self, key: str) -> int:
        v = self.raw(key)
        if isinstance(v, bool) or not isinstance(v, int):
            self.fail(f"expected an integer, got {_kind(v)}", key)
        return v

    def string(self, key: str) -> str:
        v = self.raw(key)
        if not isinstance(v, str):
            self.fail(f"expected a string, got {_kind(v)}", key)
        return v

    def list(self, key: str, required: bool = True) -> list[Any]:
        if not required and self.obj.get(key) is None:
            return []
        v = self.raw(key)
        if not isinstance(v, list):
            self.fail(f"expected a list, got {_kind(v)}", key)
        return v

    def child(self, key: str) -> _Fields:
        return _Fields(self.name, self.raw(key), _join(self.path, key))

    def weights(self, key: str) -> dict[str, float]:
        if self.obj.get(key) is None:
            return {}
        obj = self.child(key)
        return {k: _number(v, lambda r, k=k: obj.fail(r, k)) for k, v in obj.obj.items()}


def _join(path: str, key: str | int) -> str:
    if isinstance(key, int):
        return f"{path}[{key}]"
    return f"{path}.{key}" if path else key


def _kind(v: Any) -> str:
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "a boolean"
    if isinstance(v, (int, float)):
        return "a number"
    if isinstance(v, str):
        return "a string"
    if isinstance(v, list):
        return "a list"
    return "an object"


def _number(v: Any, fail: Callable[[str], None]) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        fail(f"expected a number, got {_kind(v)}")
    f = float(v)
    if not math.isfinite(f):
        # Python reads 1e400 as inf; the Rust reader refuses it the same way.
        fail("number out of range")
    return f


def _keys(fields: _Fields, key: str, required: bool) -> list[Key]:
    out = []
    for i, raw in enumerate(fields.list(key, required)):
        k = _Fields(fields.name, raw, _join(_join(fields.path, key), i))
        out.append(
            Key(k.number("frame"), k.number("value"), k.number("in_slope"), k.number("out_slope"))
        )
    return out


def _samples(fields: _Fields) -> list[float]:
    return [
        _number(v, lambda r, i=i: fields.fail(r, f"samples[{i}]"))
        for i, v in enumerate(fields.list("samples", required=False))
    ]


def _read_bytes(path: str) -> bytes:
    try:
        with open(path, "rb") as f:
            return f.read()
    except OSError as e:
        raise FormatError(path, f"cannot read: {e.strerror or e}") from None


def anim_from_str(data: bytes | str, name: str = "<anim.json>") -> Anim:
    doc = _fields_of(_load(data, name, ANIM_FORMAT), name)
    channels = []
    for i, raw in enumerate(doc.list("channels")):
        c = _Fields(name, raw, f"channels[{i}]")
        channels.append(AnimChannel(c.string("name"), _keys(c, "keys", False), _samples(c)))
    anim = Anim(
        doc.number("fps"),
        doc.integer("start_frame"),
        doc.integer("end_frame"),
        channels,
        _units(doc),
        _curve_types(doc),
    )
    _check(anim_problems(anim), name)
    return anim


def read_anim(path: str) -> Anim:
    return anim_from_str(_read_bytes(path), path)


def publish_from_str(data: bytes | str, name: str = "<publish.json>") -> Publish:
    doc = _fields_of(_load(data, name, PUBLISH_FORMAT), name)
    audio = doc.obj.get("audio")
    if audio is not None and not isinstance(audio, str):
        doc.fail(f"expected a string or null, got {_kind(audio)}", "audio")
    manner = doc.obj.get("manner")
    if manner is not None and not isinstance(manner, str):
        doc.fail(f"expected a string, got {_kind(manner)}", "manner")
    files_obj = doc.child("files")
    files = {}
    for k, v in files_obj.obj.items():
        if not isinstance(v, str):
            files_obj.fail(f"expected a string, got {_kind(v)}", k)
        files[k] = v
    p = Publish(
        character=doc.string("character"),
        seq=doc.string("seq"),
        shot=doc.string("shot"),
        publish_version=doc.integer("publish_version"),
        anim=doc.string("anim"),
        audio=audio,
        audio_start_frame=doc.number("audio_start_frame"),
        emotion=doc.weights("emotion"),
        files=files,
        published_at=doc.string("published_at"),
        manner=manner,
    )
    _check(publish_problems(p), name)
    return p


def read_publish(path: str) -> Publish:
    return publish_from_str(_read_bytes(path), path)


def keys_from_str(data: bytes | str, name: str = "<keys.json>") -> KeyFile:
    doc = _fields_of(_load(data, name, KEYS_FORMAT), name)
    model = doc.child("model")
    audio = doc.child("audio")
    settings = doc.obj.get("settings") or {}
    if not isinstance(settings, dict):
        doc.fail(f"expected an object, got {_kind(settings)}", "settings")
    channels = []
    for i, raw in enumerate(doc.list("channels")):
        c = _Fields(name, raw, f"channels[{i}]")
        channels.append(KeyChannel(c.string("name"), c.string("part"), _keys(c, "keys", True)))
    kf = KeyFile(
        fps=doc.number("fps"),
        start_frame=doc.integer("start_frame"),
        end_frame=doc.integer("end_frame"),
        character=doc.string("character"),
        model_id=model.string("id"),
        model_version=model.integer("version"),
        audio_sha256=audio.string("sha256"),
        channels=channels,
        settings=settings,
        units=_units(doc),
        curve_types=_curve_types(doc),
        emotions=_strings(doc, "emotions"),
        result_version=doc.integer("result_version") if "result_version" in doc.obj else None,
        notes=_strings(doc, "notes"),
    )
    _check(keys_problems(kf), name)
    return kf


def read_keys(path: str) -> KeyFile:
    return keys_from_str(_read_bytes(path), path)


def settings_from_str(data: bytes | str, name: str = "<settings.json>") -> dict[str, Any]:
    """The settings sidecar as a dict without `format`/`version` (the form a key file echoes)."""
    doc = _load(data, name, SETTINGS_FORMAT)
    body = {k: v for k, v in doc.items() if k not in ("format", "version")}
    _check(settings_problems(body), name)
    return body


def read_settings(path: str) -> dict[str, Any]:
    return settings_from_str(_read_bytes(path), path)


def _units(doc: _Fields) -> dict[str, str] | None:
    if doc.obj.get("units") is None:
        return None
    u = doc.child("units")
    return {"linear": u.string("linear"), "angular": u.string("angular")}


def _curve_types(doc: _Fields) -> dict[str, str]:
    raw = doc.obj.get("curve_types")
    if raw is None:
        return {}
    c = doc.child("curve_types")
    return {k: c.string(k) for k in raw}


def _strings(doc: _Fields, key: str) -> list[str]:
    raw = doc.obj.get(key)
    if raw is None:
        return []
    if not isinstance(raw, list) or not all(isinstance(x, str) for x in raw):
        doc.fail("expected a list of strings", key)
    return list(raw)


def _fields_of(doc: dict[str, Any], name: str) -> _Fields:
    return _Fields(name, doc, "")


def _check(problem: str | None, name: str) -> None:
    if problem:
        raise FormatError(name, problem)


# --- validation (the rules the Rust side enforces) ------------------------------------------------

_BAD_NAME_CHARS = re.compile(r'[\s;{}"]')
_HEX64 = re.compile(r"^[0-9a-f]{64}$")
_RFC3339 = re.compile(
    r"^(\d{4})-(\d{2})-(\d{2})[Tt](\d{2}):(\d{2}):(\d{2})(\.\d+)?([Zz]|[+-]\d{2}:\d{2})$"
)


def channel_name_problem(name: str) -> str | None:
    """Channel names are `node.attribute` without namespace and become `.anim` tokens."""
    if not name:
        return "a channel has an empty name"
    if _BAD_NAME_CHARS.search(name) or any(ord(c) < 32 for c in name):
        return f'channel name {json.dumps(name)} contains whitespace or one of ;{{}}"'
    if ":" in name:
        return (
            f"channel name {json.dumps(name)} has a namespace; channel names are "
            "node.attribute without namespace"
        )
    node, dot, attr = name.partition(".")
    if not (node and dot and attr):
        return f"channel name {json.dumps(name)} is not of the form node.attribute"
    return None


def keys_problem(keys: Sequence[Key], owner: str) -> str | None:
    for i, k in enumerate(keys):
        for what in ("frame", "value", "in_slope", "out_slope"):
            v = getattr(k, what)
            if not isinstance(v, (int, float)) or not math.isfinite(v):
                return f"{owner}: keys[{i}].{what} is not a finite number ({v!r})"
    for i, (a, b) in enumerate(zip(keys, keys[1:])):
        if b.frame == a.frame:
            return (
                f"{owner}: keys[{i}] and keys[{i + 1}] are both at frame {a.frame} "
                "(duplicate frame)"
            )
        if b.frame < a.frame:
            return (
                f"{owner}: keys out of frame order: keys[{i + 1}] at frame {b.frame} comes after "
                f"keys[{i}] at frame {a.frame}"
            )
    return None


def _unique_problem(names: Iterable[str]) -> str | None:
    seen: set[str] = set()
    for n in names:
        if n in seen:
            return f"channel {json.dumps(n)} appears twice (duplicate channel name)"
        seen.add(n)
    return None


def _fps_range_problem(fps: float, start: int, end: int) -> str | None:
    if not math.isfinite(fps) or fps <= 0:
        return f"fps must be positive, got {fps}"
    if end < start:
        return f"end_frame {end} is before start_frame {start}"
    return None


def weights_problem(weights: Mapping[str, float], owner: str) -> str | None:
    for name, w in weights.items():
        if not name.strip():
            return f"{owner}: an emotion has an empty name"
        if isinstance(w, bool) or not isinstance(w, (int, float)) or not math.isfinite(w):
            return f"{owner}: weight of {json.dumps(name)} is not a finite number"
        if w < 0:
            return f"{owner}: weight of {json.dumps(name)} is negative ({w})"
    return None


def component_problem(value: str, what: str) -> str | None:
    """Names that become folder or file names: no separators, not `.`/`..`."""
    if not value.strip():
        return f"{what} is empty"
    if value in (".", "..") or "/" in value or "\\" in value or any(ord(c) < 32 for c in value):
        return f"{what} {json.dumps(value)} must be a plain name (no path separators)"
    return None


def anim_problems(anim: Anim) -> str | None:
    p = _fps_range_problem(anim.fps, anim.start_frame, anim.end_frame)
    if p:
        return p
    if not anim.channels:
        return "no channels"
    for c in anim.channels:
        owner = f"channel {json.dumps(c.name)}"
        p = channel_name_problem(c.name) or keys_problem(c.keys, owner)
        if p:
            return p
        if not c.keys and not c.samples:
            return f"{owner} has neither keys nor samples"
        if c.samples and len(c.samples) != anim.frame_count:
            return (
                f"{owner} has {len(c.samples)} samples, but frames {anim.start_frame}..="
                f"{anim.end_frame} are {anim.frame_count} (end_frame - start_frame + 1)"
            )
        for i, s in enumerate(c.samples):
            if not math.isfinite(s):
                return f"{owner}: samples[{i}] is not a finite number ({s!r})"
    return _unique_problem(c.name for c in anim.channels) or _described_problem(
        anim.units, anim.curve_types, [c.name for c in anim.channels]
    )


def _described_problem(
    units: Mapping[str, str] | None, curve_types: Mapping[str, str], channels: Sequence[str]
) -> str | None:
    """The optional `units` and `curve_types`: Maya's names, types of the file's channels."""
    if units is not None:
        if units.get("linear") not in LINEAR_UNITS:
            return (
                f"units.linear {json.dumps(units.get('linear'))} is not one of Maya's linear "
                f"units ({', '.join(LINEAR_UNITS)})"
            )
        if units.get("angular") not in ANGULAR_UNITS:
            return (
                f"units.angular {json.dumps(units.get('angular'))} is not one of Maya's angular "
                f"units ({', '.join(ANGULAR_UNITS)})"
            )
    for name, kind in curve_types.items():
        if name not in channels:
            return f"curve_types names {json.dumps(name)}, which is not a channel"
        if kind not in CURVE_TYPES:
            return f"curve_types[{json.dumps(name)}] {json.dumps(kind)} is not one of {CURVE_TYPES}"
    return None


def publish_problems(p: Publish) -> str | None:
    for value, what in ((p.character, "character"), (p.seq, "seq"), (p.shot, "shot")):
        prob = component_problem(value, what)
        if prob:
            return prob
    if p.publish_version < 1:
        return "publish_version must be 1 or more"
    prob = component_problem(p.anim, "anim") or (
        component_problem(p.audio, "audio") if p.audio is not None else None
    )
    if prob:
        return prob
    if not math.isfinite(p.audio_start_frame):
        return "audio_start_frame is not a finite number"
    prob = weights_problem(p.emotion, "emotion") or (
        component_problem(p.manner, "manner") if p.manner is not None else None
    )
    if prob:
        return prob
    for f, h in p.files.items():
        prob = component_problem(f, "a file name in files")
        if prob:
            return prob
        if not _HEX64.match(h):
            return f"files[{json.dumps(f)}] is not a sha256 in lower-case hex: {json.dumps(h)}"
    for what, f in (("anim", p.anim), ("audio", p.audio)):
        if f is not None and f not in p.files:
            return f"files has no sha256 for the {what} file {json.dumps(f)}"
    m = _RFC3339.match(p.published_at)
    if not m or not (
        1 <= int(m.group(2)) <= 12
        and 1 <= int(m.group(3)) <= 31
        and int(m.group(4)) <= 23
        and int(m.group(5)) <= 59
        and int(m.group(6)) <= 60
    ):
        return (
            f"published_at {json.dumps(p.published_at)} is not an RFC 3339 time like "
            "2026-03-01T14:05:09Z"
        )
    return None


def keys_problems(kf: KeyFile) -> str | None:
    p = _fps_range_problem(kf.fps, kf.start_frame, kf.end_frame)
    if p:
        return p
    if not kf.character.strip():
        return "character is empty"
    if not kf.model_id.strip():
        return "model.id is empty"
    if kf.model_version < 0:
        return "model.version must not be negative"
    if not _HEX64.match(kf.audio_sha256):
        return f"audio.sha256 is not a sha256 in lower-case hex: {json.dumps(kf.audio_sha256)}"
    p = settings_problems(kf.settings)
    if p:
        return f"settings: {p}"
    for c in kf.channels:
        owner = f"channel {json.dumps(c.name)}"
        p = channel_name_problem(c.name)
        if p:
            return p
        if not c.part.strip():
            return f"{owner} has an empty part"
        if not c.keys:
            return f"{owner} has no keys"
        p = keys_problem(c.keys, owner)
        if p:
            return p
    if kf.result_version is not None and kf.result_version < 1:
        return "result_version must be 1 or more"
    if len(kf.notes) > MAX_NOTES:
        return f"{len(kf.notes)} notes, more than the {MAX_NOTES} allowed"
    for i, n in enumerate(kf.notes):
        if not n.strip() or len(n) > MAX_NOTE_CHARS:
            return f"notes[{i}] is empty or longer than {MAX_NOTE_CHARS} characters"
    return _unique_problem(c.name for c in kf.channels) or _described_problem(
        kf.units, kf.curve_types, [c.name for c in kf.channels]
    )


def settings_problems(s: Mapping[str, Any]) -> str | None:
    """The checks of the settings fields the hooks write (the daemon checks the rest again)."""
    for key in ("character", "manner"):
        name = s.get(key)
        if name is not None and (not isinstance(name, str) or not name.strip()):
            return f"{key} must be a non-empty name, got {name!r}"
    emotion = s.get("emotion")
    if isinstance(emotion, dict):
        p = weights_problem(emotion, "emotion")
        if p:
            return p
    elif isinstance(emotion, list):
        last = None
        for i, k in enumerate(emotion):
            if not isinstance(k, dict) or not isinstance(k.get("weights"), dict):
                return f"emotion[{i}] must be {{frame, weights}}"
            frame = k.get("frame")
            if isinstance(frame, bool) or not isinstance(frame, (int, float)):
                return f"emotion[{i}].frame is not a number"
            if last is not None and frame <= last:
                return f"emotion keys out of frame order at emotion[{i}]"
            last = frame
            p = weights_problem(k["weights"], f"emotion[{i}]")
            if p:
                return p
    elif emotion is not None:
        return "emotion must be weights by name or a list of {frame, weights}"
    density = s.get("key_density")
    if density is not None and (
        isinstance(density, bool) or not isinstance(density, (int, float)) or not density > 0
    ):
        return f"key_density must be a number > 0, got {density!r}"
    filters = s.get("filters")
    if filters is not None:
        if not isinstance(filters, dict):
            return "filters must be an object"
        tangent = filters.get("tangent")
        if tangent is not None and tangent not in ("model", "clamped", "flat", "linear"):
            return f"filters.tangent must be model, clamped, flat or linear, got {tangent!r}"
        rate = filters.get("rate")
        if rate is not None and (isinstance(rate, bool) or not isinstance(rate, int) or rate < 1):
            return f"filters.rate must be an integer >= 1, got {rate!r}"
        value = filters.get("value")
        if value is not None and not isinstance(value, dict):
            return "filters.value must be an object"
    start = s.get("start_frame")
    if start is not None and (isinstance(start, bool) or not isinstance(start, int)):
        return f"start_frame must be an integer (the shot frame the audio starts at), got {start!r}"
    smooth = s.get("smooth")
    if smooth is not None:
        if not isinstance(smooth, dict):
            return "smooth must be sigma by part"
        for part, sigma in smooth.items():
            if isinstance(sigma, bool) or not isinstance(sigma, (int, float)) or sigma < 0:
                return f"smooth.{part} must be a number >= 0"
    return None


# --- writing ------------------------------------------------------------------------------------


def _key_json(k: Key) -> dict[str, float]:
    return {
        "frame": float(k.frame),
        "value": float(k.value),
        "in_slope": float(k.in_slope),
        "out_slope": float(k.out_slope),
    }


def anim_to_bytes(anim: Anim) -> bytes:
    """Compact, as the Rust writer: anim files carry thousands of samples."""
    p = anim_problems(anim)
    if p:
        raise FormatError("<anim.json>", f"refusing to write: {p}")
    channels = []
    for c in anim.channels:
        ch: dict[str, Any] = {"name": c.name}
        if c.keys:
            ch["keys"] = [_key_json(k) for k in c.keys]
        if c.samples:
            ch["samples"] = [float(s) for s in c.samples]
        channels.append(ch)
    doc = {
        "format": ANIM_FORMAT,
        "version": VERSION,
        "fps": float(anim.fps),
        "start_frame": anim.start_frame,
        "end_frame": anim.end_frame,
        "channels": channels,
    }
    _describe(doc, anim.units, anim.curve_types)
    return _dumps(doc, pretty=False)


def _describe(
    doc: dict[str, Any], units: Mapping[str, str] | None, curve_types: Mapping[str, str]
) -> None:
    """The optional fields, written only when there is something to say (as the Rust side)."""
    if units is not None:
        doc["units"] = {"linear": units["linear"], "angular": units["angular"]}
    if curve_types:
        doc["curve_types"] = dict(sorted(curve_types.items()))


def publish_to_bytes(p: Publish) -> bytes:
    prob = publish_problems(p)
    if prob:
        raise FormatError("<publish.json>", f"refusing to write: {prob}")
    doc = {
        "format": PUBLISH_FORMAT,
        "version": VERSION,
        "character": p.character,
        "seq": p.seq,
        "shot": p.shot,
        "publish_version": p.publish_version,
        "anim": p.anim,
        "audio": p.audio,
        "audio_start_frame": float(p.audio_start_frame),
        "emotion": {k: float(v) for k, v in sorted(p.emotion.items())},
        "files": dict(sorted(p.files.items())),
        "published_at": p.published_at,
    }
    if p.manner is not None:
        doc["manner"] = p.manner
    return _dumps(doc, pretty=True)


def keys_to_bytes(kf: KeyFile) -> bytes:
    p = keys_problems(kf)
    if p:
        raise FormatError("<keys.json>", f"refusing to write: {p}")
    doc: dict[str, Any] = {
        "format": KEYS_FORMAT,
        "version": VERSION,
        "fps": float(kf.fps),
        "start_frame": kf.start_frame,
        "end_frame": kf.end_frame,
        "character": kf.character,
        "model": {"id": kf.model_id, "version": kf.model_version},
        "audio": {"sha256": kf.audio_sha256},
        "settings": kf.settings,
        "channels": [
            {"name": c.name, "part": c.part, "keys": [_key_json(k) for k in c.keys]}
            for c in kf.channels
        ],
    }
    _describe(doc, kf.units, kf.curve_types)
    if kf.emotions:
        doc["emotions"] = list(kf.emotions)
    if kf.result_version is not None:
        doc["result_version"] = kf.result_version
    if kf.notes:
        doc["notes"] = list(kf.notes)
    return _dumps(doc, pretty=True)


def settings_to_bytes(settings: Mapping[str, Any]) -> bytes:
    p = settings_problems(settings)
    if p:
        raise FormatError("<settings.json>", f"refusing to write: {p}")
    doc = {"format": SETTINGS_FORMAT, "version": VERSION}
    doc.update({k: v for k, v in settings.items() if k not in ("format", "version")})
    return _dumps(doc, pretty=True)


def _dumps(doc: Any, pretty: bool) -> bytes:
    # allow_nan=False: JSON has no NaN; the validation above already refused them.
    if pretty:
        text = json.dumps(doc, indent=2, allow_nan=False, ensure_ascii=False)
    else:
        text = json.dumps(doc, separators=(",", ":"), allow_nan=False, ensure_ascii=False)
    return (text + "\n").encode("utf-8")


def write_anim(path: str, anim: Anim) -> None:
    write_atomic(path, _renamed(anim_to_bytes, anim, path))


def write_publish(path: str, p: Publish) -> None:
    write_atomic(path, _renamed(publish_to_bytes, p, path))


def write_keys(path: str, kf: KeyFile) -> None:
    write_atomic(path, _renamed(keys_to_bytes, kf, path))


def write_settings(path: str, settings: Mapping[str, Any]) -> None:
    write_atomic(path, _renamed(settings_to_bytes, settings, path))


def _renamed(to_bytes: Callable[[Any], bytes], value: Any, path: str) -> bytes:
    """Runs a serialiser so that its refusal names the file it was for."""
    try:
        return to_bytes(value)
    except FormatError as e:
        raise FormatError(path, e.reason) from None


_counter = itertools.count()


def write_atomic(path: str, data: bytes) -> None:
    """`path` holds either its old content or all of `data`: a temp file in the same folder (a
    rename across file systems is not atomic), fsync, rename, then fsync of the folder."""
    folder = os.path.dirname(os.path.abspath(path))
    temp = os.path.join(folder, f".{os.path.basename(path)}.tmp-{os.getpid()}-{next(_counter)}")
    try:
        fd = os.open(temp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        try:
            view = memoryview(data)
            while view:
                view = view[os.write(fd, view) :]
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(temp, path)
    except OSError as e:
        with contextlib.suppress(OSError):
            os.remove(temp)
        raise FormatError(path, f"cannot write: {e.strerror or e}") from None
    _sync_dir(folder)


def copy_atomic(source: str, dest: str) -> None:
    """Copies a file atomically (as `write_atomic`), streaming rather than reading it whole."""
    folder = os.path.dirname(os.path.abspath(dest))
    temp = os.path.join(folder, f".{os.path.basename(dest)}.tmp-{os.getpid()}-{next(_counter)}")
    try:
        with open(source, "rb") as src:
            fd = os.open(temp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
            try:
                for chunk in iter(lambda: src.read(1 << 16), b""):
                    view = memoryview(chunk)
                    while view:
                        view = view[os.write(fd, view) :]
                os.fsync(fd)
            finally:
                os.close(fd)
        os.replace(temp, dest)
    except OSError as e:
        with contextlib.suppress(OSError):
            os.remove(temp)
        which = source if getattr(e, "filename", None) == source else dest
        raise FormatError(which, f"cannot copy {source} to {dest}: {e.strerror or e}") from None
    _sync_dir(folder)


def _sync_dir(folder: str) -> None:
    # Best effort: Windows (and some network file systems) cannot fsync a folder.
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def sha256_file(path: str) -> str:
    """Lower-case hex sha256 of a file's content (the form publish.json stores)."""
    h = hashlib.sha256()
    try:
        with open(path, "rb") as f:
            for chunk in iter(lambda: f.read(1 << 16), b""):
                h.update(chunk)
    except OSError as e:
        raise FormatError(path, f"cannot read: {e.strerror or e}") from None
    return h.hexdigest()
