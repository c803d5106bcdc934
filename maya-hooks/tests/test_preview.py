"""The live preview client against a stand-in daemon on loopback, and the preview session:
slider moves re-key the rig without undo records, Apply is one undo step, Cancel restores."""

from __future__ import annotations

import base64
import json
import socket
from pathlib import Path

import pytest

from audio2rig_hooks import formats, pull
from audio2rig_hooks.curves import Key
from audio2rig_hooks.errors import DaemonError, HookError
from audio2rig_hooks.layout import Layout
from audio2rig_hooks.preview import DaemonClient, PreviewSession, preview_settings
from audio2rig_hooks.pull import LAYER, PullOptions
from conftest import FakeDaemon, write_wav
from memory_scene import MemoryScene
from test_formats import key_file


def answer_by_emotion(req: dict) -> tuple[int, bytes]:
    """Like the daemon: keys whose height follows the happy weight."""
    happy = req.get("settings", {}).get("emotion", {}).get("happy", 0.0)
    kf = key_file()
    kf.channels[0].keys = [Key(0, 0.0), Key(10, happy), Key(20, 0.0)]
    kf.settings = req.get("settings", {})
    return 200, formats.keys_to_bytes(kf)


def test_client_posts_the_wav_and_settings(daemon: FakeDaemon, tmp_path: Path):
    daemon.respond = answer_by_emotion
    wav = write_wav(tmp_path / "line.wav", 0.5)
    client = DaemonClient(daemon.url)
    settings = preview_settings(
        emotion={"happy": 0.7, "sad": 0.0}, key_density=0.5, tangent="clamped", rate=2
    )
    kf = client.preview(wav=str(wav), settings=settings, character="shirley")
    req = daemon.requests[-1]
    assert req["_path"] == "/preview" and req["_content_type"] == "application/json"
    assert req["path"] == str(wav) and req["character"] == "shirley"
    assert req["settings"] == {
        "emotion": {"happy": 0.7},
        "key_density": 0.5,
        "filters": {"tangent": "clamped", "rate": 2},
    }
    assert kf.channels[0].keys[1].value == 0.7
    # By content, for a daemon that cannot see the artist's files.
    client.preview(wav_bytes=wav.read_bytes())
    assert base64.b64decode(daemon.requests[-1]["wav_base64"]) == wav.read_bytes()


def test_daemon_errors_are_reported(daemon: FakeDaemon, tmp_path: Path):
    client = DaemonClient(daemon.url)
    daemon.respond = lambda req: (422, json.dumps({"error": "line.wav: not a WAV file"}).encode())
    with pytest.raises(DaemonError, match="/preview: 422 line.wav: not a WAV file"):
        client.preview(wav="line.wav")
    daemon.respond = lambda req: (200, b'{"format": "audio2rig-anim", "version": 1}')
    with pytest.raises(HookError, match="/preview response: this is an audio2rig-anim file"):
        client.preview(wav="line.wav")
    with pytest.raises(HookError, match="one of them"):
        client.preview()
    with pytest.raises(HookError, match="preview settings: key_density"):
        client.preview(wav="x.wav", settings={"key_density": -1})


def test_no_daemon_is_a_clear_error():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # nothing listens once closed
    client = DaemonClient(f"http://127.0.0.1:{port}", timeout=2)
    with pytest.raises(DaemonError, match="no audio2rig daemon answers.*AUDIO2RIG_API"):
        client.preview(wav="line.wav")


def rig() -> MemoryScene:
    s = MemoryScene(30.0, (1001, 1100))
    s.add("shirley:FgBlendShape.mouth_funnel_dl", [Key(990, 0.2), Key(1005, 0.4, 0.01, 0.01)])
    s.add("shirley:jaw_ctrl.translateY", value=0.5)
    return s


def test_preview_session_updates_applies_and_cancels(daemon: FakeDaemon):
    daemon.respond = answer_by_emotion
    s = rig()
    before = {p: list(k) for p, k in s.keys.items()}
    session = PreviewSession(
        s, DaemonClient(daemon.url), "line.wav", PullOptions(namespace="shirley", align_to=1001)
    )
    funnel = "shirley:FgBlendShape.mouth_funnel_dl"
    for w in (0.2, 0.6, 0.9):
        session.update(preview_settings(emotion={"happy": w}))
        assert s.value(funnel, 1011) == pytest.approx(w)
    # Slider moves leave no undo records.
    assert s.undo_log == [] and s.changes_with_undo == 0 and s.changes_without_undo == 6
    session.cancel()
    assert s.keys == before and "shirley:jaw_ctrl.translateY" not in s.keys
    assert s.values["shirley:jaw_ctrl.translateY"] == 0.5
    with pytest.raises(HookError, match="already applied or cancelled"):
        session.update({})

    session = PreviewSession(
        s, DaemonClient(daemon.url), "line.wav", PullOptions(namespace="shirley", align_to=1001)
    )
    session.update(preview_settings(emotion={"happy": 0.3}))
    session.update(preview_settings(emotion={"happy": 0.8}))
    report = session.apply()
    assert report is not None
    # Apply: one undo chunk holding the last preview's keys.
    assert s.undo_log == ["audio2rig pull"]
    assert s.value(funnel, 1011) == pytest.approx(0.8)
    assert [k.frame for k in s.keys[funnel]] == [990, 1001, 1011, 1021]
    session.cancel()  # after apply: nothing to restore
    assert s.value(funnel, 1011) == pytest.approx(0.8)


def test_preview_apply_onto_a_layer(daemon: FakeDaemon):
    daemon.respond = answer_by_emotion
    s = rig()
    session = PreviewSession(
        s,
        DaemonClient(daemon.url),
        "line.wav",
        PullOptions(namespace="shirley", mode=LAYER, layer_name="preview"),
    )
    session.update(preview_settings(emotion={"happy": 0.5}))
    session.apply()
    assert s.layers["preview"]["shirley:FgBlendShape.mouth_funnel_dl"][1].value == 0.5
    # The base curve is back to how it was before the preview.
    assert s.keys["shirley:FgBlendShape.mouth_funnel_dl"] == [
        Key(990, 0.2),
        Key(1005, 0.4, 0.01, 0.01),
    ]


def test_results_of_a_shot_through_the_api(daemon: FakeDaemon, tmp_path: Path):
    """A workstation that does not see the results folder asks the daemon where the results are
    (GET /results/{seq}/{shot}) and reads the newest key file."""
    path = tmp_path / "elsewhere" / "line.keys.json"
    path.parent.mkdir()
    formats.write_keys(str(path), key_file())
    listing = {
        "seq": "sq010",
        "shot": "sh0020",
        "keys": [{"name": "line", "path": str(path), "summary": None}],
        "errors": [
            {"name": "old", "path": str(tmp_path / "gone.error.json"), "error": {"error": "x"}}
        ],
    }
    daemon.respond_get = lambda p: (200, json.dumps(listing).encode())
    client = DaemonClient(daemon.url)
    results = client.results("sq010", "sh0020")
    assert daemon.requests[-1]["_path"] == "/results/sq010/sh0020"
    assert [r.name for r in results] == ["line", "old"]
    layout = Layout(str(tmp_path / "show"))  # no results folder on this machine
    assert pull.latest_result(layout, "sq010", "sh0020", client) == key_file()
    with pytest.raises(HookError, match="plain name"):
        client.results("sq010", "../etc")
    daemon.respond_get = lambda p: (200, b"[]")
    with pytest.raises(DaemonError, match="not a results listing"):
        client.results("sq010", "sh0020")
