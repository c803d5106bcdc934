"""The folder conventions (docs/design.md, "Folders"), as patterns relative to the show root (the
Rust side's `daemon/src/show/layout.rs`; the same defaults and the same placeholders).

```
<root>/{seq}/{shot}/publish/anim/{character}/v{version}/   publish.json, anim.json, audio.wav
<root>/{seq}/{shot}/audio2rig/in/                          drops: <name>.wav (+ <name>.json)
<root>/{seq}/{shot}/audio2rig/out/                         <name>.keys.json (+ .anim, .mel,
                                                           .error.json, <name>.vNNN.keys.json)
```
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from typing import Callable

from .errors import HookError

PUBLISH_PATTERN = "{seq}/{shot}/publish/anim/{character}/v{version}"
DROPS_PATTERN = "{seq}/{shot}/audio2rig/in"
RESULTS_PATTERN = "{seq}/{shot}/audio2rig/out"
PUBLISH_FILE = "publish.json"
ANIM_FILE = "anim.json"
AUDIO_FILE = "audio.wav"

_PLACEHOLDER = re.compile(r"\{(seq|shot|character|version)\}")


@dataclass
class Layout:
    """A show root with its folder patterns (defaults, or the `AUDIO2RIG_*_PATTERN` variables)."""

    root: str
    publish: str = PUBLISH_PATTERN
    drops: str = DROPS_PATTERN
    results: str = RESULTS_PATTERN

    @classmethod
    def from_env(cls, root: str | None = None) -> Layout:
        root = root or os.environ.get("AUDIO2RIG_ROOT")
        if not root:
            raise HookError("no show root: set AUDIO2RIG_ROOT (or pass root)")
        return cls(
            root,
            os.environ.get("AUDIO2RIG_PUBLISH_PATTERN", PUBLISH_PATTERN),
            os.environ.get("AUDIO2RIG_DROPS_PATTERN", DROPS_PATTERN),
            os.environ.get("AUDIO2RIG_RESULTS_PATTERN", RESULTS_PATTERN),
        )

    def __post_init__(self) -> None:
        last = self.publish.rstrip("/").rsplit("/", 1)[-1]
        if "{version}" not in last:
            raise HookError(
                f"publish pattern {self.publish!r}: {{version}} must be in its last folder"
            )

    def _render(self, pattern: str, **values: str) -> str:
        def fill(m: re.Match[str]) -> str:
            key = m.group(1)
            if key not in values:
                raise HookError(f"pattern {pattern!r} needs {{{key}}}")
            return values[key]

        return os.path.join(self.root, *_PLACEHOLDER.sub(fill, pattern).split("/"))

    def publish_dir(self, seq: str, shot: str, character: str, version: int) -> str:
        return self._render(
            self.publish, seq=seq, shot=shot, character=character, version=f"{version:03d}"
        )

    def versions_dir(self, seq: str, shot: str, character: str) -> str:
        return os.path.dirname(self.publish_dir(seq, shot, character, 1))

    def result_dir(self, seq: str, shot: str) -> str:
        return self._render(self.results, seq=seq, shot=shot)

    def drop_dir(self, seq: str, shot: str) -> str:
        return self._render(self.drops, seq=seq, shot=shot)

    def versions(self, seq: str, shot: str, character: str) -> list[int]:
        """Version numbers that have a folder (complete or not), ascending."""
        last = self.publish.rstrip("/").rsplit("/", 1)[-1]
        values = {"seq": seq, "shot": shot, "character": character}
        rx = _component_regex(last, lambda key: values[key] if key != "version" else None)
        folder = self.versions_dir(seq, shot, character)
        try:
            names = os.listdir(folder)
        except FileNotFoundError:
            return []
        found = []
        for name in names:
            m = rx.fullmatch(name)
            if m and os.path.isdir(os.path.join(folder, name)):
                found.append(int(m.group("version")))
        return sorted(found)

    def complete_versions(self, seq: str, shot: str, character: str) -> list[int]:
        return [
            v
            for v in self.versions(seq, shot, character)
            if os.path.isfile(os.path.join(self.publish_dir(seq, shot, character, v), PUBLISH_FILE))
        ]

    def next_version(self, seq: str, shot: str, character: str) -> int:
        """One above every existing folder, incomplete ones included (one may be being written)."""
        existing = self.versions(seq, shot, character)
        return existing[-1] + 1 if existing else 1

    def shot_of(self, path: str) -> tuple[str, str] | None:
        """(seq, shot) of a file or folder below the root, read off the publish pattern's leading
        `{seq}/{shot}` folders (e.g. a Maya scene saved in the shot folder)."""
        rel = os.path.relpath(os.path.abspath(path), os.path.abspath(self.root))
        if rel.startswith(".."):
            return None
        comps = rel.replace("\\", "/").split("/")
        values: dict[str, str] = {}
        for pattern_part, comp in zip(self.publish.split("/"), comps):
            names = _PLACEHOLDER.findall(pattern_part)
            if set(names) - {"seq", "shot"} or {"seq", "shot"} <= set(values):
                break
            m = _component_regex(pattern_part, lambda key: None).fullmatch(comp)
            if not m:
                return None
            values.update(m.groupdict())
        if "seq" in values and "shot" in values:
            return values["seq"], values["shot"]
        return None


def _component_regex(part: str, value: Callable[[str], str | None]) -> re.Pattern[str]:
    """A regex for one folder name of a pattern: placeholders with a value match it literally,
    the others become named groups (`{version}` digits, others any text)."""
    rx = ""
    for i, piece in enumerate(_PLACEHOLDER.split(part)):
        if i % 2 == 0:
            rx += re.escape(piece)
        elif value(piece) is not None:
            rx += re.escape(value(piece) or "")
        else:
            rx += rf"(?P<{piece}>\d+)" if piece == "version" else rf"(?P<{piece}>.+?)"
    return re.compile(rx)


@dataclass
class Result:
    """A result of the shot's results folder: `<name>.keys.json`, or `<name>.error.json` when
    that drop failed (newer than its key file, if any)."""

    name: str
    keys_path: str | None
    error_path: str | None
    mtime: float


_VERSIONED = re.compile(r"(?P<name>.+)\.v(?P<version>\d{3,})")


def split_result_version(stem: str) -> tuple[str, int] | None:
    """`line1.v003` -> (`line1`, 3): the daemon keeps every result as `<name>.vNNN.keys.json`
    beside the newest, `<name>.keys.json`; None for a plain name."""
    m = _VERSIONED.fullmatch(stem)
    return (m.group("name"), int(m.group("version"))) if m else None


def result_versions(folder: str, name: str) -> dict[int, str]:
    """The versions of a result in a results folder: NNN -> path of `<name>.vNNN.keys.json`."""
    try:
        entries = os.listdir(folder)
    except OSError:
        return {}
    out = {}
    for entry in entries:
        if entry.endswith(".keys.json"):
            split = split_result_version(entry[: -len(".keys.json")])
            if split is not None and split[0] == name:
                out[split[1]] = os.path.join(folder, entry)
    return dict(sorted(out.items()))


def find_results(layout: Layout, seq: str, shot: str) -> list[Result]:
    """The shot's results, newest first."""
    folder = layout.result_dir(seq, shot)
    try:
        entries = os.listdir(folder)
    except FileNotFoundError:
        return []
    by_name: dict[str, Result] = {}
    for entry in entries:
        for suffix, kind in ((".keys.json", "keys"), (".error.json", "error")):
            if entry.endswith(suffix) and not entry.startswith("."):
                name = entry[: -len(suffix)]
                if split_result_version(name) is not None:
                    continue  # an older version of `<name>.keys.json`
                path = os.path.join(folder, entry)
                mtime = os.path.getmtime(path)
                r = by_name.setdefault(name, Result(name, None, None, mtime))
                if kind == "keys":
                    r.keys_path = path
                else:
                    r.error_path = path
                r.mtime = max(r.mtime, mtime)
    results = list(by_name.values())
    for r in results:
        # A failure older than the key file is from an earlier attempt.
        if (
            r.keys_path
            and r.error_path
            and os.path.getmtime(r.error_path) < os.path.getmtime(r.keys_path)
        ):
            r.error_path = None
    return sorted(results, key=lambda r: (-r.mtime, r.name))
