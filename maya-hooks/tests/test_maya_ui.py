"""Maya's UI layer against the recording stand-in: start-up (deferred, none in batch mode), the
menu and shelf button, pull's missing-controller question, and the live preview window driving
the daemon through its slider callbacks."""

from __future__ import annotations

import json
import runpy
import sys
import types
from pathlib import Path
from typing import Any

import pytest

from audio2rig_hooks import formats, maya_ui
from audio2rig_hooks.curves import Key
from audio2rig_hooks.errors import DaemonError
from audio2rig_hooks.preview import DaemonClient
from conftest import HOOKS, FakeDaemon
from fake_maya import FakeMaya, FakeMel, install_api
from test_formats import key_file
from test_maya_adapter import maya


def test_install_adds_menu_and_shelf_button():
    m, mel = FakeMaya(), FakeMel()
    assert maya_ui.install(m, mel)
    menu = m.ui[maya_ui.MENU]
    assert menu["parent"] == "MayaWindow" and menu["label"] == "audio2rig"
    labels = [w.get("label") for w in m.widgets("menuItem")]
    assert labels[:5] == [
        "Publish Shot Animation...",
        "Key the Shot's Sound",
        "Pull Latest Result",
        "Pull Key File...",
        "Live Preview...",
    ]
    (button,) = m.widgets("shelfButton")
    assert button["parent"] == maya_ui.SHELF and button["sourceType"] == "python"
    assert "ui.preview_window()" in button["command"]
    # Installing again replaces rather than duplicates.
    maya_ui.install(m, mel)
    assert len(m.widgets("menu")) == 1


def test_nothing_is_installed_in_batch_mode():
    m = FakeMaya()
    m.batch = True
    assert not maya_ui.install(m, FakeMel())
    assert m.ui == {}


def test_user_setup_defers_and_skips_batch(monkeypatch: pytest.MonkeyPatch):
    for batch in (False, True):
        m = FakeMaya()
        m.batch = batch
        deferred: list[Any] = []
        maya_pkg = types.ModuleType("maya")
        maya_pkg.cmds = m  # type: ignore[attr-defined]
        maya_pkg.utils = types.SimpleNamespace(executeDeferred=deferred.append)  # type: ignore
        monkeypatch.setitem(sys.modules, "maya", maya_pkg)
        monkeypatch.setitem(sys.modules, "maya.cmds", m)  # type: ignore[arg-type]
        monkeypatch.setitem(sys.modules, "maya.utils", maya_pkg.utils)  # type: ignore[arg-type]
        monkeypatch.setitem(sys.modules, "maya.mel", FakeMel())  # type: ignore[arg-type]
        maya_pkg.mel = sys.modules["maya.mel"]  # type: ignore[attr-defined]
        runpy.run_path(str(HOOKS / "scripts" / "userSetup.py"))
        assert len(deferred) == (0 if batch else 1)
        assert m.ui == {}  # nothing before Maya's UI exists
        if not batch:
            deferred[0]()
            assert maya_ui.MENU in m.ui


def test_module_file_points_at_the_package():
    mod = (HOOKS / "audio2rig.mod").read_text().splitlines()
    assert mod[0].split()[:2] == ["+", "audio2rig"] and mod[0].split()[-1] == "."
    assert (HOOKS / "scripts" / "audio2rig_hooks" / "__init__.py").exists()


def shot_maya(tmp_path: Path) -> FakeMaya:
    m = maya(tmp_path)
    m.option_vars.update(
        {
            "audio2rig_root": str(tmp_path / "show"),
            "audio2rig_character": "shirley",
            "audio2rig_namespace": "shirley",
        }
    )
    m.scene_name = str(tmp_path / "show" / "sq010" / "sh0020" / "maya" / "anim.ma")
    return m


def test_pull_latest_asks_before_setting_part_of_the_channels(tmp_path: Path):
    m = shot_maya(tmp_path)
    out = tmp_path / "show" / "sq010" / "sh0020" / "audio2rig" / "out"
    out.mkdir(parents=True)
    kf = key_file()
    kf.channels[1].name = "tongue_ctrl.up"  # the rig has no tongue
    formats.write_keys(str(out / "line.keys.json"), kf)
    m.dialog_answers = ["Cancel"]
    maya_ui.pull_latest(m)
    (dialog,) = m.called("confirmDialog")
    assert "tongue_ctrl.up: no such controller" in dialog[1]["message"]
    assert not m.called("setKeyframe")
    m.dialog_answers = ["Set the others"]
    maya_ui.pull_latest(m)
    # Aligned to the sound's start frame (1001): the file's frame 12 is 1013.
    assert m.frames("shirley:FgBlendShape.mouth_funnel_dl") == [1001, 1013, 1018.5]


def test_menu_actions_show_errors_in_a_dialog(monkeypatch: pytest.MonkeyPatch):
    m = FakeMaya()
    maya_ui.install(m, FakeMel())
    item = next(w for w in m.widgets("menuItem") if w.get("label") == "Pull Latest Result")
    # Menu items call the actions with no arguments: they find maya.cmds themselves.
    monkeypatch.setitem(sys.modules, "maya", types.SimpleNamespace(cmds=m))
    item["command"]()
    (dialog,) = m.called("confirmDialog")
    assert "no show root" in dialog[1]["message"]
    assert m.warnings and "no show root" in m.warnings[0]


def test_preview_window_sliders_drive_the_daemon(
    tmp_path: Path, daemon: FakeDaemon, monkeypatch: pytest.MonkeyPatch
):
    def answer(req: dict) -> tuple[int, bytes]:
        kf = key_file(emotions=["neutral", "sad", "smug"])
        w = req.get("settings", {}).get("emotion", {}).get("sad", 0.0)
        kf.channels[0].keys = [Key(0, 0.0), Key(10, w), Key(20, 0.0)]
        return 200, formats.keys_to_bytes(kf)

    daemon.respond = answer
    m = shot_maya(tmp_path)
    install_api(monkeypatch, m)
    plug = "shirley:FgBlendShape.mouth_funnel_dl"
    m.key(plug, 995, 0.25)
    before = m.curve_state(m._base_curve_name(plug))
    ctl = maya_ui.preview_window(m, DaemonClient(daemon.url))
    # The window opened and asked once with the defaults.
    assert maya_ui.PREVIEW_WINDOW in m.ui and len(daemon.requests) == 1
    assert daemon.requests[0]["path"] == str(tmp_path / "line.wav")
    assert daemon.requests[0]["character"] == "shirley"
    assert "manner" not in daemon.requests[0].get("settings", {})
    sliders = {w["label"]: w for w in m.widgets("floatSliderGrp")}
    # A slider per emotion of the model (as its answer names them), not a fixed six.
    assert {"neutral", "sad", "smug"} <= set(sliders) and "happy" not in sliders
    assert "key density" in sliders
    # Releasing the "sad" slider at 0.6 re-keys the rig at once, without undo records.
    sliders["sad"]["changeCommand"](0.6)
    assert daemon.requests[-1]["settings"]["emotion"] == {"sad": 0.6}
    assert m.cmd_getAttr(plug, time=1011) == pytest.approx(0.6)
    assert m.open_chunks == 0 and not any("openChunk" in k for a, k in m.called("undoInfo"))
    # Dragging asks at most every min_interval; the release always asks.
    n = len(daemon.requests)
    ctl.clock = lambda: 1e9  # long after the last request, then no time passes
    sliders["sad"]["dragCommand"](0.7)
    sliders["sad"]["dragCommand"](0.8)
    assert len(daemon.requests) == n + 1
    sliders["key density"]["changeCommand"](0.5)
    assert daemon.requests[-1]["settings"]["key_density"] == 0.5
    # Cancel restores the curve as it was and closes the window.
    cancel = next(w for w in m.widgets("button") if w["label"] == "Cancel")
    cancel["command"]()
    assert m.curve_state(m._base_curve_name(plug)) == before
    assert maya_ui.PREVIEW_WINDOW not in m.ui


def test_preview_apply_is_one_undo_step(
    tmp_path: Path, daemon: FakeDaemon, monkeypatch: pytest.MonkeyPatch
):
    daemon.respond = lambda req: (200, formats.keys_to_bytes(key_file()))
    m = shot_maya(tmp_path)
    install_api(monkeypatch, m)
    maya_ui.preview_window(m, DaemonClient(daemon.url))
    apply = next(w for w in m.widgets("button") if w["label"] == "Apply")
    apply["command"]()
    chunks = [k for a, k in m.called("undoInfo") if "openChunk" in k]
    assert chunks == [{"openChunk": True, "chunkName": "audio2rig pull"}]
    assert m.open_chunks == 0 and m.undo_state is True
    assert m.frames("shirley:FgBlendShape.mouth_funnel_dl") == [1001, 1013, 1018.5]
    # The uiDeleted job (closing the window) then finds nothing to restore.
    (job,) = m.widgets("scriptJob")
    job["uiDeleted"][1]()
    assert len(m.frames("shirley:FgBlendShape.mouth_funnel_dl")) == 3


def test_preview_lists_what_cannot_be_set_once_and_can_stop(
    tmp_path: Path, daemon: FakeDaemon, monkeypatch: pytest.MonkeyPatch
):
    daemon.respond = lambda req: (200, formats.keys_to_bytes(key_file()))
    m = shot_maya(tmp_path)
    install_api(monkeypatch, m)
    m.lock("shirley:jaw_ctrl.translateY")
    m.dialog_answers = ["Cancel"]
    maya_ui.preview_window(m, DaemonClient(daemon.url))
    (dialog,) = m.called("confirmDialog")
    assert "jaw_ctrl.translateY: locked" in dialog[1]["message"]
    # Stopped before any change, and no window.
    assert not m.curves and maya_ui.PREVIEW_WINDOW not in m.ui
    m.dialog_answers = ["Preview the others"]
    ctl = maya_ui.preview_window(m, DaemonClient(daemon.url))
    assert m.frames("shirley:FgBlendShape.mouth_funnel_dl") == [1001, 1013, 1018.5]
    assert m._base_curve_name("shirley:jaw_ctrl.translateY") is None
    ctl.cancel()
    assert not m.curves


def test_preview_by_face_part(tmp_path: Path, daemon: FakeDaemon, monkeypatch: pytest.MonkeyPatch):
    def answer(req: dict) -> tuple[int, bytes]:
        kf = key_file()
        kf.channels[1].part = "jaw"
        return 200, formats.keys_to_bytes(kf)

    daemon.respond = answer
    m = shot_maya(tmp_path)
    install_api(monkeypatch, m)
    ctl = maya_ui.preview_window(m, DaemonClient(daemon.url))
    boxes = {w["label"]: w for w in m.widgets("checkBox")}
    assert set(boxes) == {"mouth", "jaw"}
    boxes["mouth"]["changeCommand"](False)
    # The mouth goes back to how it was; the jaw keeps previewing.
    assert m._base_curve_name("shirley:FgBlendShape.mouth_funnel_dl") is None
    assert m.frames("shirley:jaw_ctrl.translateY") == [1004]
    ctl.apply()
    assert m._base_curve_name("shirley:FgBlendShape.mouth_funnel_dl") is None
    assert m.frames("shirley:jaw_ctrl.translateY") == [1004]


def test_pulled_results_window_re_applies_a_newer_version(tmp_path: Path):
    m = shot_maya(tmp_path)
    out = tmp_path / "show" / "sq010" / "sh0020" / "audio2rig" / "out"
    out.mkdir(parents=True)
    kf = key_file(result_version=1)
    for name in ("line.v001.keys.json", "line.keys.json"):
        formats.write_keys(str(out / name), kf)
    maya_ui.pull_latest(m)
    records = maya_ui.pulls_window(m)
    assert [r["result_version"] for r in records] == [1]
    assert not m.widgets("button")  # nothing newer
    texts = [w["label"] for w in m.widgets("text")]
    assert any(
        t.startswith("line v001: model m-7f3a v4, frames 1001..1041, replace") for t in texts
    )
    newer = key_file(result_version=2)
    newer.channels[0].keys[1] = Key(12, 0.9, 0.0, 0.0)
    formats.write_keys(str(out / "line.v002.keys.json"), newer)
    maya_ui.pulls_window(m)
    (button,) = m.widgets("button")
    assert button["label"] == "Re-apply the newer v002"
    button["command"]()
    assert m.value_at("shirley:FgBlendShape.mouth_funnel_dl", 1013) == pytest.approx(0.9)
    assert [r["result_version"] for r in maya_ui.pull_records(maya_ui.MayaScene(m))] == [1, 2]


def test_publish_window_offers_the_models_emotions(tmp_path: Path):
    m = shot_maya(tmp_path)
    maya_ui.publish_window(m)
    labels = [w["label"] for w in m.widgets("floatSliderGrp")]
    assert labels == list(maya_ui.DEFAULT_EMOTIONS)  # no result to ask yet
    out = tmp_path / "show" / "sq010" / "sh0020" / "audio2rig" / "out"
    out.mkdir(parents=True)
    formats.write_keys(str(out / "line.keys.json"), key_file(emotions=["calm", "furious"]))
    m.ui.clear()
    maya_ui.publish_window(m)
    assert [w["label"] for w in m.widgets("floatSliderGrp")] == ["calm", "furious"]


def test_publish_options_carry_the_manner_from_the_settings(tmp_path: Path):
    m = shot_maya(tmp_path)
    layout = maya_ui.layout_for(m)
    assert maya_ui.publish_options(m, layout, {}).manner is None
    m.option_vars["audio2rig_manner"] = "oh"
    opts = maya_ui.publish_options(m, layout, {"happy": 1.0})
    assert (opts.character, opts.manner, dict(opts.emotion)) == ("shirley", "oh", {"happy": 1.0})


def test_preview_asks_in_the_settings_manner(
    tmp_path: Path, daemon: FakeDaemon, monkeypatch: pytest.MonkeyPatch
):
    daemon.respond = lambda req: (200, formats.keys_to_bytes(key_file()))
    m = shot_maya(tmp_path)
    m.option_vars["audio2rig_manner"] = "oh"
    install_api(monkeypatch, m)
    ctl = maya_ui.preview_window(m, DaemonClient(daemon.url))
    assert daemon.requests[0]["settings"]["manner"] == "oh"
    ctl.set_key_density(0.5)
    last = daemon.requests[-1]["settings"]
    assert (last["manner"], last["key_density"]) == ("oh", 0.5)
    assert not [w for w in m.widgets("text") if w["label"].startswith("Note:")]


def test_preview_window_shows_the_key_files_notes(
    tmp_path: Path, daemon: FakeDaemon, monkeypatch: pytest.MonkeyPatch
):
    note = 'keyed in the cast\'s default manner "pucker", as nothing named a manner'
    daemon.respond = lambda req: (200, formats.keys_to_bytes(key_file(notes=[note])))
    m = shot_maya(tmp_path)
    install_api(monkeypatch, m)
    maya_ui.preview_window(m, DaemonClient(daemon.url))
    (shown,) = [w for w in m.widgets("text") if w["label"].startswith("Note:")]
    assert shown["label"] == f"Note: {note}" and shown["wordWrap"] is True


def status_body(manners: list[str], doubts: list[dict[str, Any]] | None = None) -> bytes:
    """`GET /status` as the daemon answers it (daemon/src/service/status.rs: `models[]` with
    each character's `manners`, the default first, and `manner_doubts`; none for a character
    without)."""
    model: dict[str, Any] = {"character": "shirley", "versions": 1, "rejected": 0}
    if manners:
        model["manners"] = manners
    if doubts:
        model["manner_doubts"] = doubts
    return json.dumps({"queue": {}, "models": [model, {"character": "sam"}]}).encode()


def doubt(take: str) -> dict[str, Any]:
    """A `manner_doubts` entry as the daemon serialises core/src/manner_check.rs's MannerDoubt."""
    channel = {"name": "mouth_pucker_l", "std": 0.0, "manner_std": 0.12, "like_std": None}
    return {
        "take": take,
        "manner": "pucker",
        "named": True,
        "like": "oh",
        "distance": 1.25,
        "like_distance": 0.17,
        "channels": [channel],
    }


def test_publish_window_shows_the_daemons_doubt_on_this_shots_manner(
    tmp_path: Path, daemon: FakeDaemon
):
    doubts = [doubt("sq010/sh0020/shirley/v002"), doubt("sq010/sh0030/shirley/v001")]
    daemon.respond_get = lambda path: (200, status_body(["pucker", "oh"], doubts))
    m = shot_maya(tmp_path)
    maya_ui.publish_window(m, DaemonClient(daemon.url))
    shown = [w["label"] for w in m.widgets("text") if w["label"].startswith("Check:")]
    assert shown == [
        "Check: v002 of this shot is published as 'pucker' but its curves move like the 'oh' "
        "shots (mouth_pucker_l moves by 0.000, the 'pucker' shots by 0.120): check its manner, "
        "and publish again if it is wrong"
    ]
    # A publish that names no manner trains as the default: the window says so.
    unnamed = {**doubt("sq010/sh0020/shirley/v003"), "named": False}
    daemon.respond_get = lambda path: (200, status_body(["pucker", "oh"], [unnamed]))
    m.ui.clear()
    maya_ui.publish_window(m, DaemonClient(daemon.url))
    (label,) = [w["label"] for w in m.widgets("text") if w["label"].startswith("Check:")]
    assert label.startswith(
        "Check: v003 of this shot names no manner (so trains as the default, 'pucker') but"
    )
    # Another shot's doubt is not this one's.
    daemon.respond_get = lambda path: (200, status_body(["pucker", "oh"], doubts[1:]))
    m.ui.clear()
    maya_ui.publish_window(m, DaemonClient(daemon.url))
    assert not [w for w in m.widgets("text") if w["label"].startswith("Check:")]


def test_publish_window_offers_the_cast_manners(
    tmp_path: Path, daemon: FakeDaemon, monkeypatch: pytest.MonkeyPatch
):
    daemon.respond_get = lambda path: (200, status_body(["pucker", "oh"]))
    published: list[Any] = []

    class Published:
        def summary(self) -> str:
            return "published"

    monkeypatch.setattr(
        maya_ui, "publish", lambda scene, layout, opts: published.append(opts) or Published()
    )
    m = shot_maya(tmp_path)
    m.option_vars["audio2rig_manner"] = "oh"
    maya_ui.publish_window(m, DaemonClient(daemon.url))
    assert daemon.requests[-1]["_path"] == "/status"
    (menu,) = [n for n, w in m.ui.items() if w.get("label") == "Manner of this shot"]
    items = [w["label"] for w in m.widgets("menuItem") if w["parent"] == f"{menu}|OptionMenu"]
    assert items == ["pucker (default)", "oh"]
    assert m.cmd_optionMenuGrp(menu, query=True, value=True) == "oh"  # the settings' manner
    m.cmd_optionMenuGrp(menu, edit=True, select=1)
    publish = next(w for w in m.widgets("button") if w["label"] == "Publish")
    publish["command"]()
    # The shot is published in the manner chosen, which the settings (and the preview) keep.
    assert [o.manner for o in published] == ["pucker"]
    assert m.option_vars["audio2rig_manner"] == "pucker"


def test_publish_window_without_manners_offers_a_field(
    tmp_path: Path, daemon: FakeDaemon, monkeypatch: pytest.MonkeyPatch
):
    m = shot_maya(tmp_path)
    m.option_vars["audio2rig_manner"] = "oh"
    for answer in [(200, status_body([])), (503, b'{"error": "starting"}')]:
        daemon.respond_get = lambda path, answer=answer: answer
        m.ui.clear()
        maya_ui.publish_window(m, DaemonClient(daemon.url))
        assert not [w for w in m.widgets("optionMenuGrp") if "Manner" in w["label"]]
        (field,) = [w for w in m.widgets("textFieldGrp") if w["label"] == "Manner (empty: none)"]
        assert field["text"] == "oh"


def test_daemon_client_refuses_a_malformed_status(daemon: FakeDaemon):
    client = DaemonClient(daemon.url)
    daemon.respond_get = lambda path: (200, status_body(["pucker", "oh"]))
    assert client.manners("shirley") == ["pucker", "oh"] and client.manners("sam") == []
    for body in [
        b'{"models": 3}',
        b"[]",
        b'{"models": [{"character": "shirley", "manners": [1]}]}',
        b'{"models": [{"character": "shirley", "manner_doubts": {}}]}',
        b'{"models": [{"character": "shirley", "manner_doubts": [{"take": "a/b/c/v001"}]}]}',
    ]:
        daemon.respond_get = lambda path, body=body: (200, body)
        with pytest.raises(DaemonError, match="status"):
            client.manners("shirley")
