"""The daemon's local API, and live preview on top of it: `POST /preview` turns a WAV and
settings into keys (an `audio2rig-keys` document) without a drop; the session puts them on the
rig at once, and Apply keeps them (one undo step) or Cancel puts back what was there.

The endpoints used (maya-hooks/README.md documents them):

    POST {base}/preview   Content-Type: application/json
    {"path": "/abs/path/to/line.wav"}            or {"wav_base64": "<the WAV's bytes>"}
     + "settings": {...audio2rig-settings fields...}, optional "character": "shirley"
    -> 200 with an audio2rig-keys document; an error is a 4xx/5xx with {"error": "..."}.
    GET {base}/results/{seq}/{shot}
    -> {"keys": [{"name", "path", ...}], "errors": [{"name", "path", "error"}]}

Standard library only (urllib): Maya's Python has no `requests`.
"""

from __future__ import annotations

import base64
import json
import os
import urllib.error
import urllib.parse
import urllib.request
from dataclasses import dataclass, replace
from typing import Any, Callable, Mapping, Sequence

from . import formats
from .dcc import Scene
from .errors import DaemonError, HookError
from .formats import KeyFile
from .layout import Result
from .pull import REPLACE, PullOptions, PullPlan, PullReport, apply, plan, record_pull

DEFAULT_URL = "http://127.0.0.1:7450"
URL_ENV = "AUDIO2RIG_API"


def default_url() -> str:
    return os.environ.get(URL_ENV, DEFAULT_URL).rstrip("/")


@dataclass(frozen=True)
class MannerDoubt:
    """A published take whose curves move like another manner than the one it trains as (the
    daemon's `manner_doubts`, docs/character.md, "Manners")."""

    take: str  # seq/shot/character/vNNN
    manner: str
    like: str
    # The channel that tells most: (name, its std in the take, in `manner`'s other takes).
    channel: tuple[str, float, float] | None
    # Whether its publish names `manner` (else it trains as the cast's default).
    named: bool = True

    @staticmethod
    def parse(d: Any, url: str) -> MannerDoubt:
        try:
            take, manner, like = (d[k] for k in ("take", "manner", "like"))
            channels = d.get("channels") or []
            first = channels[0] if channels else None
            channel = (
                (str(first["name"]), float(first["std"]), float(first["manner_std"]))
                if first
                else None
            )
        except (KeyError, TypeError, AttributeError, ValueError, IndexError) as e:
            raise DaemonError(f"{url}: not a manner doubt ({e})") from None
        named = d.get("named", True)
        if not all(isinstance(x, str) for x in (take, manner, like)) or not isinstance(named, bool):
            raise DaemonError(f"{url}: a manner doubt's take and manners must be names")
        return MannerDoubt(take, manner, like, channel, named)

    def of_shot(self, seq: str, shot: str) -> bool:
        return self.take.startswith(f"{seq}/{shot}/")

    def summary(self) -> str:
        version = self.take.rsplit("/", 1)[-1]
        label = (
            f"is published as {self.manner!r}"
            if self.named
            else f"names no manner (so trains as the default, {self.manner!r})"
        )
        text = f"{version} of this shot {label} but its curves move like the {self.like!r} shots"
        if self.channel:
            name, std, manner_std = self.channel
            text += f" ({name} moves by {std:.3f}, the {self.manner!r} shots by {manner_std:.3f})"
        return text + ": check its manner, and publish again if it is wrong"


@dataclass(frozen=True)
class CharacterStatus:
    manners: list[str]
    manner_doubts: list[MannerDoubt]


class DaemonClient:
    """A client of the daemon's local API (on loopback: the daemon binds 127.0.0.1)."""

    def __init__(self, base_url: str | None = None, timeout: float = 30.0) -> None:
        self.base_url = (base_url or default_url()).rstrip("/")
        self.timeout = timeout

    def preview(
        self,
        wav: str | None = None,
        wav_bytes: bytes | None = None,
        settings: Mapping[str, Any] | None = None,
        character: str | None = None,
    ) -> KeyFile:
        """Keys for a WAV (by path, which the daemon must see, or by content) and settings."""
        if (wav is None) == (wav_bytes is None):
            raise HookError("preview needs a WAV path or its bytes (one of them)")
        body: dict[str, Any] = {}
        if wav is not None:
            # The daemon reads it itself: an absolute path inside its watched roots.
            body["path"] = os.path.abspath(wav)
        else:
            body["wav_base64"] = base64.b64encode(wav_bytes or b"").decode("ascii")
        if settings:
            problem = formats.settings_problems(settings)
            if problem:
                raise HookError(f"preview settings: {problem}")
            body["settings"] = dict(settings)
        if character:
            body["character"] = character
        url = f"{self.base_url}/preview"
        data = self._request(url, body)
        return formats.keys_from_str(data, f"{url} response")

    def results(self, seq: str, shot: str) -> list[Result]:
        """The shot's results as the daemon lists them, newest first (by the files' times where
        this machine sees them, else in the daemon's order)."""
        for value, what in ((seq, "seq"), (shot, "shot")):
            problem = formats.component_problem(value, what)
            if problem:
                raise HookError(problem)
        url = f"{self.base_url}/results/{urllib.parse.quote(seq)}/{urllib.parse.quote(shot)}"
        raw = self._request(url, None)
        try:
            doc = json.loads(raw.decode("utf-8"))
            entries = [(e["name"], e["path"], "keys") for e in doc.get("keys", [])]
            entries += [(e["name"], e["path"], "error") for e in doc.get("errors", [])]
        except (ValueError, KeyError, TypeError, AttributeError) as e:
            raise DaemonError(f"{url}: not a results listing ({e})") from None
        by_name: dict[str, Result] = {}
        for order, (name, path, kind) in enumerate(entries):
            try:
                mtime = os.path.getmtime(path)
            except OSError:
                mtime = -float(order)
            r = by_name.setdefault(name, Result(name, None, None, mtime))
            if kind == "keys":
                r.keys_path = path
            else:
                r.error_path = path
            r.mtime = max(r.mtime, mtime)
        return sorted(by_name.values(), key=lambda r: -r.mtime)

    def character_status(self, character: str) -> CharacterStatus:
        """What the daemon's `GET /status` says of `character`: its cast's manners (the default
        first; none for a character without) and its newest model's manner doubts."""
        url = f"{self.base_url}/status"
        raw = self._request(url, None)
        try:
            models = json.loads(raw.decode("utf-8"))["models"]
            entry = next((m for m in models if m["character"] == character), {})
            manners = entry.get("manners", [])
            doubts = entry.get("manner_doubts", [])
        except (ValueError, KeyError, TypeError, AttributeError) as e:
            raise DaemonError(f"{url}: not a status report ({e})") from None
        if not isinstance(manners, list) or not all(isinstance(m, str) for m in manners):
            raise DaemonError(f"{url}: manners of {character!r} are not a list of names")
        if not isinstance(doubts, list):
            raise DaemonError(f"{url}: manner doubts of {character!r} are not a list")
        return CharacterStatus(manners, [MannerDoubt.parse(d, url) for d in doubts])

    def manners(self, character: str) -> list[str]:
        """[`character_status`]'s manners."""
        return self.character_status(character).manners

    def _request(self, url: str, body: Mapping[str, Any] | None) -> bytes:
        request = urllib.request.Request(
            url,
            data=None if body is None else json.dumps(body).encode("utf-8"),
            headers={"Content-Type": "application/json", "Accept": "application/json"},
            method="GET" if body is None else "POST",
        )
        try:
            with urllib.request.urlopen(request, timeout=self.timeout) as response:
                return response.read()
        except urllib.error.HTTPError as e:
            raise DaemonError(f"{url}: {e.code} {_error_message(e)}") from None
        except urllib.error.URLError as e:
            raise DaemonError(
                f"{url}: no audio2rig daemon answers ({e.reason}); start it, or point "
                f"{URL_ENV} at it"
            ) from None
        except OSError as e:  # timeouts and resets
            raise DaemonError(f"{url}: {e}") from None


def _error_message(e: urllib.error.HTTPError) -> str:
    try:
        raw = e.read()
        doc = json.loads(raw.decode("utf-8"))
        if isinstance(doc, dict) and doc.get("error"):
            return str(doc["error"])
        return raw.decode("utf-8", "replace")[:500]
    except (OSError, ValueError):
        return str(e.reason)


def preview_settings(
    emotion: Mapping[str, float] | None = None,
    key_density: float | None = None,
    tangent: str | None = None,
    rate: int | None = None,
    value: Mapping[str, float] | None = None,
    smooth: Mapping[str, float] | None = None,
    manner: str | None = None,
) -> dict[str, Any]:
    """Settings (the sidecar's fields) from the preview window's controls; absent = default."""
    out: dict[str, Any] = {}
    if manner:
        out["manner"] = manner
    if emotion is not None:
        out["emotion"] = {k: float(v) for k, v in emotion.items() if v > 0}
    if key_density is not None:
        out["key_density"] = float(key_density)
    filters: dict[str, Any] = {}
    if tangent is not None:
        filters["tangent"] = tangent
    if rate is not None and rate > 1:
        filters["rate"] = int(rate)
    if value:
        filters["value"] = dict(value)
    if filters:
        out["filters"] = filters
    if smooth:
        out["smooth"] = dict(smooth)
    return out


class PreviewSession:
    """Previews keys on the rig: `update` replaces the rig's curves with the daemon's answer,
    without undo records (through the scene's preview writer: on Maya one OpenMaya call per
    curve); `apply` keeps the last answer as one undo step; `cancel` restores exactly what was
    there.

    Controllers that cannot take keys are found at the first answer: `confirm(problems)` is asked
    once (the UI's dialog); False cancels the preview before anything changed."""

    def __init__(
        self,
        scene: Scene,
        client: DaemonClient,
        wav: str,
        options: PullOptions | None = None,
        character: str | None = None,
        confirm: Callable[[list[str]], bool] | None = None,
    ) -> None:
        self.scene = scene
        self.client = client
        self.wav = wav
        self.character = character
        self.options = options or PullOptions()
        self.confirm = confirm
        self._writer = scene.preview_writer()
        self._candidates: dict[tuple[str, ...], list[str]] = {}
        self._checked: dict[str, str] = {}
        self._last: PullPlan | None = None
        self._last_keys: KeyFile | None = None
        self._asked = False
        self.problems: list[str] = []
        self.closed = False

    @property
    def last(self) -> PullPlan | None:
        return self._last

    @property
    def last_keys(self) -> KeyFile | None:
        """The daemon's last answer (its `emotions` name the model's)."""
        return self._last_keys

    def update(self, settings: Mapping[str, Any]) -> PullPlan:
        """Asks the daemon and shows its keys on the rig at once."""
        self._check_open()
        keys = self.client.preview(wav=self.wav, settings=settings, character=self.character)
        opts = replace(self.options, mode=REPLACE, allow_missing=True)
        names = tuple(c.name for c in keys.channels)
        if names not in self._candidates:
            self._candidates[names] = self.scene.candidate_plugs(list(names))
        p = plan(keys, self._candidates[names], self.scene.fps(), opts)
        # Each plug is checked once per session.
        new = [plug for plug in p.curves if plug not in self._checked]
        if new:
            found = self.scene.plug_problems(new)
            self._checked.update({plug: found.get(plug, "") for plug in new})
        blocked = {plug: why for plug, why in self._checked.items() if why and plug in p.curves}
        p.blocked.update(
            {c: blocked[plug] for c, plug in p.mapping.found.items() if plug in blocked}
        )
        for plug in blocked:
            p.curves.pop(plug)
        self.problems = p.problems()
        if self.problems and not self._asked and self.confirm is not None:
            self._asked = True
            if not self.confirm(self.problems):
                self.cancel()
                raise HookError("preview cancelled: " + "; ".join(self.problems))
        self._asked = True
        with self.scene.without_undo():
            self._writer.show(p.curves, p.start, p.end)
        self.scene.redraw()
        self._last, self._last_keys = p, keys
        return p

    def set_parts(self, parts: Sequence[str] | None) -> None:
        """From now on only these face parts (None: all); what was shown goes back first."""
        self._check_open()
        self._restore()
        self._writer = self.scene.preview_writer()
        self.options = replace(self.options, parts=list(parts) if parts is not None else None)

    def apply(self) -> PullReport | None:
        """Keeps the last preview: the rig goes back to how it was, then the keys are set in one
        undo chunk (in the options' mode), so one undo returns to before the preview; the pull is
        recorded with the scene."""
        self._check_open()
        last, keys = self._last, self._last_keys
        self._restore()
        self.closed = True
        if last is None or keys is None:
            return None
        report = apply(self.scene, last, self.options)
        record_pull(self.scene, keys, self.options, report, None)
        return report

    def cancel(self) -> None:
        """Puts back what was there before the preview."""
        if self.closed:
            return
        self._restore()
        self.closed = True

    def _restore(self) -> None:
        with self.scene.without_undo():
            self._writer.restore()
        self.scene.redraw()

    def _check_open(self) -> None:
        if self.closed:
            raise HookError("this preview was already applied or cancelled")
