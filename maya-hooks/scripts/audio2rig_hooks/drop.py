"""Drop (send the shot's sound to the daemon): the scene's WAV into the shot's drop folder
(`<seq>/<shot>/audio2rig/in/`, docs/design.md "Folders") beside a settings sidecar that names
the character, the manner and the sound's offset, so the keys come back for the right speaker,
in the shot's manner and on the shot's frames. The sidecar is written before the WAV, each
atomically: the daemon reads a drop's sidecar when its WAV appears."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any, Mapping

from . import formats
from .audio import wav_seconds
from .dcc import Scene
from .errors import HookError
from .layout import Layout


@dataclass
class DropOptions:
    seq: str
    shot: str
    character: str
    # The manner to key in, for a cast by manner (docs/character.md, "Manners"); None: the
    # shot's published manner, else the cast's default.
    manner: str | None = None
    # The drop's file name without `.wav`; default: the sound file's.
    name: str | None = None
    # Further settings for the sidecar (emotion, key_density, filters...), as docs/formats.md.
    settings: Mapping[str, Any] = field(default_factory=dict)


@dataclass
class DropResult:
    wav: str
    sidecar: str
    settings: dict[str, Any]
    seconds: float

    def summary(self) -> str:
        manner = self.settings.get("manner")
        wav, folder = os.path.basename(self.wav), os.path.dirname(self.wav)
        return (
            f"sent {wav} ({self.seconds:.1f} s) to {folder} for {self.settings['character']}"
            + (f" in the manner {manner}" if manner else "")
            + f", starting at frame {self.settings['start_frame']}; pull the result when the"
            " daemon has keyed it"
        )


def drop_sound(scene: Scene, layout: Layout, opts: DropOptions) -> DropResult:
    """Sends the scene's sound (the timeline's) to the shot's drop folder with its sidecar."""
    sound = scene.sound()
    if sound is None:
        raise HookError(
            "the scene has no sound on the timeline: add the dialogue to key (right-click the "
            "time slider > Audio)"
        )
    seconds = wav_seconds(sound.path)
    name = opts.name or os.path.splitext(os.path.basename(sound.path))[0]
    for value, what in ((opts.seq, "seq"), (opts.shot, "shot"), (name, "drop name")):
        problem = formats.component_problem(value, what)
        if problem:
            raise HookError(problem)
    settings: dict[str, Any] = {
        **opts.settings,
        "character": opts.character,
        # The shot frame the WAV's first sample plays at: the keys land on the shot's frames.
        "start_frame": round(sound.start_frame),
    }
    if opts.manner:
        settings["manner"] = opts.manner
    folder = layout.drop_dir(opts.seq, opts.shot)
    wav = os.path.join(folder, f"{name}.wav")
    sidecar = os.path.join(folder, f"{name}.json")
    # Checked before anything is written: a refused drop leaves the folder as it was.
    problem = formats.settings_problems(settings)
    if problem:
        raise HookError(f"{sidecar}: {problem}")
    os.makedirs(folder, exist_ok=True)
    formats.write_settings(sidecar, settings)
    formats.copy_atomic(sound.path, wav)
    return DropResult(wav, sidecar, settings, seconds)
