"""Publish (export): the character's controllers over the shot's frame range, with their keys and
their value at every frame, the shot's audio and the animator's emotion label, written into the
publish folder (docs/design.md, "Folders"): files first, `publish.json` with their sha256 last.
"""

from __future__ import annotations

import datetime
import os
import shutil
from dataclasses import dataclass, field
from typing import Mapping, Sequence

from . import formats
from .audio import wav_seconds
from .curves import max_deviation
from .dcc import Scene
from .errors import FormatError, HookError
from .formats import Anim, AnimChannel, Publish
from .layout import ANIM_FILE, AUDIO_FILE, PUBLISH_FILE, Layout
from .names import channels_for_plugs, select_nodes

# The audio may start or end this many frames off the animation (WAV lengths and frame counts
# round differently); the Rust side's AUDIO_TOLERANCE_FRAMES.
AUDIO_TOLERANCE_FRAMES = 2.0
# A channel whose keys' Hermite misses the DCC's own evaluation by more than this is reported.
DEVIATION_TOLERANCE = 1e-4


@dataclass
class PublishOptions:
    """What to publish. Controllers come from `selection_set`, `patterns` (fnmatch on names
    without namespace, e.g. `*_ctrl`) and/or `namespace`; at least one of them must be given."""

    seq: str
    shot: str
    character: str
    emotion: Mapping[str, float] = field(default_factory=dict)
    # How the shot was animated, where the character's animators differ: a cast by manner
    # learns each manner apart (docs/character.md, "Manners").
    manner: str | None = None
    selection_set: str | None = None
    patterns: Sequence[str] = ()
    namespace: str | None = None
    frame_range: tuple[int, int] | None = None
    # The WAV and its start frame; default: the scene's sound.
    audio: str | None = None
    audio_start_frame: float | None = None
    # Publish with `"audio": null` when the scene has no sound (trains the C-VAE only).
    allow_no_audio: bool = False
    version: int | None = None


@dataclass
class Capture:
    """The animation read off the scene, and what could not be carried exactly."""

    anim: Anim
    plugs: dict[str, str]
    warnings: list[str] = field(default_factory=list)
    static: list[str] = field(default_factory=list)

    @property
    def key_count(self) -> int:
        return sum(len(c.keys) for c in self.anim.channels)


@dataclass
class PublishResult:
    folder: str
    publish: Publish
    capture: Capture

    def summary(self) -> str:
        lines = [
            f"published {self.publish.character} {self.publish.seq}/{self.publish.shot} "
            f"v{self.publish.publish_version:03d}: {len(self.capture.anim.channels)} channels, "
            f"{self.capture.key_count} keys, frames {self.capture.anim.start_frame}.."
            f"{self.capture.anim.end_frame}",
            f"  {self.folder}",
        ]
        if self.publish.audio is None:
            lines.append("  no audio: this version trains the emotion model only")
        lines += [f"  warning: {w}" for w in self.capture.warnings]
        return "\n".join(lines)


def capture(scene: Scene, opts: PublishOptions) -> Capture:
    """Reads the controllers' animation off the scene."""
    if not (opts.selection_set or opts.patterns or opts.namespace is not None):
        raise HookError(
            "which controllers? give a selection set, name patterns or the character's namespace"
        )
    nodes = select_nodes(scene.nodes(opts.selection_set), opts.patterns, opts.namespace)
    if not nodes:
        raise HookError(f"no controllers match {_describe(opts)}")
    start, end = opts.frame_range or scene.frame_range()
    if end < start:
        raise HookError(f"the frame range {start}..{end} is empty")
    fps = scene.fps()
    plugs = channels_for_plugs(scene.plugs(nodes))
    channels: list[AnimChannel] = []
    warnings: list[str] = []
    static: list[str] = []
    used: dict[str, str] = {}
    curve_types: dict[str, str] = {}
    for name, plug in plugs.items():
        curve = scene.read_curve(plug)
        if curve is None or not curve.keys:
            static.append(name)
            continue
        keys = [k for k in curve.keys if start <= k.frame <= end]
        samples = scene.sample(plug, start, end)
        warnings += [f"{name}: {n}" for n in curve.notes]
        if keys:
            # Only between the first and last key in range: keys outside the range shape its ends.
            lo, hi = int(keys[0].frame) - start, int(keys[-1].frame) - start
            dev = max_deviation(keys, samples[lo : hi + 1], start + lo) if hi >= lo else 0.0
            scale = max(1.0, max(abs(s) for s in samples))
            if dev > DEVIATION_TOLERANCE * scale:
                warnings.append(
                    f"{name}: its keys' Hermite curve differs from the scene's by up to {dev:.4g} "
                    "(tangents that are not plain Hermite); its per-frame samples are exact"
                )
        channels.append(AnimChannel(name, keys, samples))
        used[name] = plug
        if curve.curve_type in formats.CURVE_TYPES:
            curve_types[name] = curve.curve_type
    if not channels:
        raise HookError(
            f"nothing to publish: none of the {len(plugs)} channels of {_describe(opts)} is "
            "animated"
        )
    # The units and curve types make the key files' .anim exports import as they were published.
    anim = Anim(fps, start, end, channels, scene.units(), curve_types)
    return Capture(anim, used, warnings, static)


def _describe(opts: PublishOptions) -> str:
    parts = []
    if opts.selection_set:
        parts.append(f"selection set {opts.selection_set!r}")
    if opts.patterns:
        parts.append(f"patterns {', '.join(opts.patterns)}")
    if opts.namespace is not None:
        parts.append(f"namespace {opts.namespace!r}")
    return " and ".join(parts)


def publish(scene: Scene, layout: Layout, opts: PublishOptions) -> PublishResult:
    """Captures the scene and writes a new publish version."""
    cap = capture(scene, opts)
    audio, audio_start = opts.audio, opts.audio_start_frame
    if audio is None:
        sound = scene.sound()
        if sound is not None:
            audio = sound.path
            audio_start = sound.start_frame if audio_start is None else audio_start
    if audio is None and not opts.allow_no_audio:
        raise HookError(
            "the scene has no sound on the timeline: add the shot's dialogue (or publish "
            "without audio, which trains the emotion model only)"
        )
    folder, pub = write_publish_folder(
        layout,
        opts.seq,
        opts.shot,
        opts.character,
        cap.anim,
        audio,
        cap.anim.start_frame if audio_start is None else audio_start,
        opts.emotion,
        opts.version,
        manner=opts.manner,
    )
    return PublishResult(folder, pub, cap)


def check_audio_range(anim: Anim, audio_start_frame: float, seconds: float, name: str) -> None:
    """The WAV, playing frames [start, start + seconds * fps), must cover the animation give or
    take AUDIO_TOLERANCE_FRAMES; anything else is usually the wrong fps or sound offset."""
    if seconds <= 0:
        raise FormatError(name, f"the audio is empty ({seconds} s)")
    audio_end = audio_start_frame + seconds * anim.fps
    first, last = float(anim.start_frame), float(anim.end_frame) + 1.0
    tol = AUDIO_TOLERANCE_FRAMES + 1e-6
    describe = (
        f"frames {anim.start_frame}..={anim.end_frame} at {anim.fps:g} fps ({anim.frame_count} "
        f"frames) do not match the audio: {seconds:.3f} s from frame {audio_start_frame:g} is "
        f"{seconds * anim.fps:.1f} frames, up to frame {audio_end:.1f}"
    )
    if first < audio_start_frame - tol:
        raise FormatError(name, f"{describe}; the animation starts before the audio")
    if last > audio_end + tol:
        raise FormatError(name, f"{describe}; the animation runs past the end of the audio")


def utc_now() -> str:
    return datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")


def write_publish_folder(
    layout: Layout,
    seq: str,
    shot: str,
    character: str,
    anim: Anim,
    audio: str | None,
    audio_start_frame: float,
    emotion: Mapping[str, float],
    version: int | None = None,
    manner: str | None = None,
) -> tuple[str, Publish]:
    """Writes a publish version: `anim.json` and `audio.wav` first (each temp file + rename), then
    `publish.json` with their sha256, so whoever sees publish.json sees a complete version. The
    version folder is created exclusively (two publishers cannot both get it) and never
    overwritten; on failure the half-written folder is removed."""
    for value, what in ((seq, "seq"), (shot, "shot"), (character, "character")):
        problem = formats.component_problem(value, what)
        if problem:
            raise HookError(problem)
    problem = formats.anim_problems(anim)
    if problem:
        raise HookError(f"refusing to publish: {problem}")
    emotion = {k: float(v) for k, v in emotion.items()}
    problem = formats.weights_problem(emotion, "emotion") or (
        formats.component_problem(manner, "manner") if manner is not None else None
    )
    if problem:
        raise HookError(problem)
    if audio is not None:
        if not os.path.isfile(audio):
            raise FormatError(audio, "the audio to publish is not a file")
        check_audio_range(anim, audio_start_frame, wav_seconds(audio), audio)

    folder, number = _claim_version(layout, seq, shot, character, version)
    try:
        files = {}
        anim_path = os.path.join(folder, ANIM_FILE)
        formats.write_anim(anim_path, anim)
        files[ANIM_FILE] = formats.sha256_file(anim_path)
        if audio is not None:
            audio_path = os.path.join(folder, AUDIO_FILE)
            formats.copy_atomic(audio, audio_path)
            files[AUDIO_FILE] = formats.sha256_file(audio_path)
        pub = Publish(
            character=character,
            seq=seq,
            shot=shot,
            publish_version=number,
            anim=ANIM_FILE,
            audio=AUDIO_FILE if audio is not None else None,
            audio_start_frame=float(audio_start_frame),
            emotion=emotion,
            files=files,
            published_at=utc_now(),
            manner=manner,
        )
        formats.write_publish(os.path.join(folder, PUBLISH_FILE), pub)
    except BaseException:
        # The folder is ours (created exclusively): leave no unfinished version behind.
        shutil.rmtree(folder, ignore_errors=True)
        raise
    return folder, pub


def _claim_version(
    layout: Layout, seq: str, shot: str, character: str, version: int | None
) -> tuple[str, int]:
    """Creates the version folder exclusively; with no version asked for, the next free one
    (retrying when another publisher takes it first)."""
    os.makedirs(layout.versions_dir(seq, shot, character), exist_ok=True)
    for _ in range(100):
        number = version if version is not None else layout.next_version(seq, shot, character)
        folder = layout.publish_dir(seq, shot, character, number)
        try:
            os.mkdir(folder)
            return folder, number
        except FileExistsError:
            if version is not None:
                if os.path.exists(os.path.join(folder, PUBLISH_FILE)):
                    raise HookError(
                        f"{folder}: version {number} is already published (versions are "
                        "immutable; publish a new one)"
                    ) from None
                raise HookError(
                    f"{folder}: version {number} is incomplete (being written, or an interrupted "
                    "publish: remove the folder if no one is publishing)"
                ) from None
    folder = layout.versions_dir(seq, shot, character)
    raise HookError(f"could not claim a new version under {folder}")


def verify(folder: str) -> Publish:
    """Reads a publish version back and re-hashes its files (for tests and TDs)."""
    pub = formats.read_publish(os.path.join(folder, PUBLISH_FILE))
    for name, expected in pub.files.items():
        actual = formats.sha256_file(os.path.join(folder, name))
        if actual != expected:
            raise FormatError(
                os.path.join(folder, name),
                f"sha256 is {actual} but publish.json says {expected} (changed after publishing?)",
            )
    return pub
