"""The Maya adapter against a recording stand-in for maya.cmds: the calls it makes, their
arguments, the tangent conversions at the scene's fps, undo chunks (closed on errors too)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from audio2rig_hooks import publish, pull
from audio2rig_hooks.curves import Key, evaluate, slope_to_maya_angle
from audio2rig_hooks.errors import HookError, MappingError
from audio2rig_hooks.layout import Layout
from audio2rig_hooks.maya_adapter import MayaScene, fps_for_unit
from audio2rig_hooks.publish import PublishOptions
from audio2rig_hooks.pull import PullOptions
from conftest import write_wav
from fake_maya import FakeMaya, FakeMel
from test_formats import key_file


def maya(tmp_path: Path | None = None) -> FakeMaya:
    m = FakeMaya()
    m.time_unit = "ntsc"
    m.min_time, m.max_time = 1001, 1030
    m.add_node("shirley:jaw_ctrl", translateY=0.0, rotateZ=0.0)
    m.add_node("shirley:brow_ctrl", raise_=0.0)
    m.add_blendshape("shirley:FgBlendShape", ["mouth_funnel_dl", "jaw_open"])
    m.add_node("bob:jaw_ctrl", translateY=0.0)
    if tmp_path is not None:
        m.add_sound("dialogue", str(write_wav(tmp_path / "line.wav", 1.0)), 1001.0)
    return m


def test_time_units():
    assert fps_for_unit("film") == 24 and fps_for_unit("ntsc") == 30
    assert fps_for_unit("23.976fps") == 23.976 and fps_for_unit("29.97df") == 29.97
    with pytest.raises(HookError, match="not a frame rate"):
        fps_for_unit("millisec")


def test_scene_queries(tmp_path: Path):
    m = maya(tmp_path)
    scene = MayaScene(m, FakeMel())
    assert scene.fps() == 30.0 and scene.frame_range() == (1001, 1030)
    sound = scene.sound()
    assert sound is not None and sound.start_frame == 1001.0
    assert m.called("timeControl") == [(("timeControl1",), {"query": True, "sound": True})]
    plugs = scene.plugs(["shirley:FgBlendShape"])
    assert plugs == [
        "shirley:FgBlendShape.envelope",
        "shirley:FgBlendShape.mouth_funnel_dl",
        "shirley:FgBlendShape.jaw_open",
    ]
    assert scene.candidate_plugs(["jaw_ctrl.translateY"]) == [
        "shirley:jaw_ctrl.translateY",
        "bob:jaw_ctrl.translateY",
    ]
    m.sets_members["face_set"] = ["shirley:jaw_ctrl", "shirley:brow_ctrl"]
    assert scene.nodes("face_set") == ["shirley:jaw_ctrl", "shirley:brow_ctrl"]
    with pytest.raises(HookError, match="not a selection set"):
        scene.nodes("nope")


def test_sound_in_batch_mode_and_ambiguity(tmp_path: Path):
    m = maya(tmp_path)
    m.batch = True
    assert MayaScene(m, FakeMel()).sound().start_frame == 1001.0
    assert not m.called("timeControl")  # no timeline in batch mode
    m.add_sound("other", str(tmp_path / "line.wav"), 0.0, on_timeline=False)
    with pytest.raises(HookError, match="2 sound nodes"):
        MayaScene(m, FakeMel()).sound()
    m.batch = False
    m.nodes["dialogue"]["attrs"]["filename"] = str(tmp_path / "gone.wav")
    with pytest.raises(HookError, match="does not exist"):
        MayaScene(m, FakeMel()).sound()


def test_read_curve_turns_angles_into_slopes_at_the_scene_fps():
    m = maya()
    m.key(
        "shirley:jaw_ctrl.translateY",
        1001,
        0.0,
        in_type="fixed",
        out_type="fixed",
        in_angle=0.0,
        out_angle=slope_to_maya_angle(0.1, 30.0),
        lock=False,
    )
    m.key(
        "shirley:jaw_ctrl.translateY",
        1012,
        1.0,
        in_type="spline",
        out_type="spline",
        in_angle=slope_to_maya_angle(-0.05, 30.0),
        out_angle=slope_to_maya_angle(-0.05, 30.0),
    )
    # A rotation curve: values in degrees, tangent angles in Maya's internal radians.
    m.key(
        "shirley:jaw_ctrl.rotateZ",
        1001,
        10.0,
        in_type="fixed",
        out_type="fixed",
        in_angle=math.degrees(math.atan(math.radians(2.0) * 30)),
        out_angle=math.degrees(math.atan(math.radians(2.0) * 30)),
    )
    m.key("shirley:jaw_ctrl.rotateZ", 1010, 20.0, in_type="step", out_type="step")
    scene = MayaScene(m, FakeMel())
    jaw = scene.read_curve("shirley:jaw_ctrl.translateY")
    assert [k.frame for k in jaw.keys] == [1001, 1012]
    assert jaw.keys[0].out_slope == pytest.approx(0.1) and jaw.keys[0].in_slope == 0.0
    assert jaw.keys[1].in_slope == pytest.approx(-0.05)
    assert jaw.notes == []
    rot = scene.read_curve("shirley:jaw_ctrl.rotateZ")
    assert rot.keys[0].out_slope == pytest.approx(2.0)  # degrees per frame
    assert rot.notes and "step tangents are not Hermite" in rot.notes[0]
    assert scene.read_curve("shirley:brow_ctrl.raise_") is None
    queried = {tuple(sorted(k)) for a, k in m.called("keyTangent") if k.get("query")}
    assert ("inAngle", "query") in queried and ("outAngle", "query") in queried


def test_weighted_curves_are_converted_and_reported():
    m = maya()
    plug = "shirley:jaw_ctrl.translateY"
    third = 3 * (12 / 3) / 30  # tangent x (s) whose handle is a third of the 12-frame segment
    m.key(plug, 1001, 0.0, in_xy=(third, 0.0), out_xy=(third, 0.4))
    m.key(plug, 1013, 1.0, in_xy=(2 * third, 0.0), out_xy=(third, 0.0))
    m.curves[plug].weighted = True
    curve = MayaScene(m, FakeMel()).read_curve(plug)
    assert curve.keys[0].out_slope == pytest.approx(0.4 / (third * 30))
    assert curve.notes == [
        "weighted tangents: 1 of 1 segments have handles off one third, whose shape Hermite "
        "keys cannot carry (keys keep the tangent directions; samples are exact)"
    ]


def test_set_keys_calls_and_resulting_curve():
    m = maya()
    plug = "shirley:FgBlendShape.mouth_funnel_dl"
    m.key(plug, 990, 0.3)
    m.key(plug, 1005, 0.9)
    scene = MayaScene(m, FakeMel())
    keys = [Key(1001, 0.0, 0.0, 0.0), Key(1012, 0.31, 0.02, -0.0375), Key(1017.5, 0.12)]
    m.calls.clear()
    scene.set_keys(plug, keys, 1001, 1030)
    names = [n for n, _, _ in m.calls]
    assert m.called("cutKey") == [((plug,), {"time": (1001, 1030), "clear": True})]
    assert m.called("setKeyframe")[1] == ((plug,), {"time": 1012, "value": 0.31})
    assert names.index("cutKey") < names.index("setKeyframe")
    fixed = [k for a, k in m.called("keyTangent") if "inAngle" in k]
    assert fixed[1] == {
        "edit": True,
        "time": (1012, 1012),
        "inTangentType": "fixed",
        "outTangentType": "fixed",
        "inAngle": pytest.approx(math.degrees(math.atan(0.02 * 30))),
        "outAngle": pytest.approx(math.degrees(math.atan(-0.0375 * 30))),
    }
    # Unlocked before the angles (a locked tangent would copy one side onto the other); locked
    # again where both sides agree.
    locks = [k["lock"] for a, k in m.called("keyTangent") if "lock" in k and "query" not in k]
    assert locks == [False, True, False, False, True]
    result = m.hermite_keys(plug)
    assert [k.frame for k in result] == [990, 1001, 1012, 1017.5]
    for got, want in zip(result[1:], keys):
        assert got.in_slope == pytest.approx(want.in_slope)
        assert got.out_slope == pytest.approx(want.out_slope)
    # What Maya evaluates is the file's Hermite.
    for f in range(1001, 1018):
        assert m.cmd_getAttr(plug, time=f) == pytest.approx(evaluate(keys, f))


def test_set_keys_on_rotation_curves_scales_to_internal_units():
    m = maya()
    scene = MayaScene(m, FakeMel())
    scene.set_keys("shirley:jaw_ctrl.rotateZ", [Key(1001, 10.0, 2.0, 2.0)], 1001, 1030)
    angle = next(k for a, k in m.called("keyTangent") if "inAngle" in k)["inAngle"]
    assert angle == pytest.approx(math.degrees(math.atan(math.radians(2.0) * 30)))
    assert scene.read_curve("shirley:jaw_ctrl.rotateZ").keys[0].in_slope == pytest.approx(2.0)


def test_pull_opens_and_closes_one_undo_chunk():
    m = maya()
    scene = MayaScene(m, FakeMel())
    pull.pull(scene, key_file(), PullOptions(namespace="shirley"))
    chunks = [k for a, k in m.called("undoInfo") if "openChunk" in k or "closeChunk" in k]
    assert chunks == [{"openChunk": True, "chunkName": "audio2rig pull"}, {"closeChunk": True}]
    first, last = (
        m.calls.index(("undoInfo", (), chunks[0])),
        m.calls.index(("undoInfo", (), chunks[1])),
    )
    sets = [i for i, c in enumerate(m.calls) if c[0] == "setKeyframe"]
    assert first < min(sets) and max(sets) < last
    assert m.open_chunks == 0


def test_undo_chunk_is_closed_when_maya_fails_half_way():
    m = maya()
    m.fail_on = "keyTangent"
    with pytest.raises(RuntimeError, match="simulated Maya error"):
        pull.pull(MayaScene(m, FakeMel()), key_file(), PullOptions(namespace="shirley"))
    assert m.open_chunks == 0
    assert m.called("undoInfo")[-1] == ((), {"closeChunk": True})


def test_missing_controllers_stop_before_any_change():
    m = maya()
    del m.nodes["shirley:FgBlendShape"]
    with pytest.raises(MappingError, match="FgBlendShape.mouth_funnel_dl: no such controller"):
        pull.pull(MayaScene(m, FakeMel()), key_file(), PullOptions(namespace="shirley"))
    assert not m.called("setKeyframe") and not m.called("undoInfo")


def test_pull_onto_an_override_layer():
    m = maya()
    report = pull.pull(
        MayaScene(m, FakeMel()), key_file(), PullOptions(namespace="shirley", mode=pull.LAYER)
    )
    assert report.layer == "audio2rig"
    assert m.layers["audio2rig"]["override"] is True
    assert sorted(m.layers["audio2rig"]["attributes"]) == [
        "shirley:FgBlendShape.mouth_funnel_dl",
        "shirley:jaw_ctrl.translateY",
    ]
    assert all(k.get("animLayer") == "audio2rig" for a, k in m.called("setKeyframe"))
    assert not m.called("cutKey")
    # Tangents go onto the layer's curve, found through the layer.
    curve = m.curves["audio2rig::shirley:FgBlendShape.mouth_funnel_dl"].name
    assert any(a == (curve,) and "inAngle" in k for a, k in m.called("keyTangent"))
    # A second layer gets a new name.
    again = pull.pull(
        MayaScene(m, FakeMel()), key_file(), PullOptions(namespace="shirley", mode=pull.LAYER)
    )
    assert again.layer == "audio2rig1"


def test_snapshot_and_restore_put_curves_back():
    m = maya()
    plug = "shirley:FgBlendShape.mouth_funnel_dl"
    m.key(
        plug,
        1001,
        0.2,
        in_type="fixed",
        out_type="fixed",
        in_angle=10.0,
        out_angle=-20.0,
        lock=False,
    )
    m.key(plug, 1010, 0.6, in_type="auto", out_type="auto")
    m.nodes["shirley:jaw_ctrl"]["attrs"]["translateY"] = 0.7
    scene = MayaScene(m, FakeMel())
    before = {t: vars(k).copy() for t, k in m.curves[plug].keys.items()}
    snap = scene.snapshot([plug, "shirley:jaw_ctrl.translateY"])
    with scene.without_undo():
        assert m.undo_state is False
        scene.set_keys(plug, [Key(1005, 1.0)], 1000, 1020)
        scene.set_keys("shirley:jaw_ctrl.translateY", [Key(1003, 5.0)], 1000, 1020)
        scene.restore(snap)
    assert m.undo_state is True
    after = {t: vars(k).copy() for t, k in m.curves[plug].keys.items()}
    assert after == before
    assert "shirley:jaw_ctrl.translateY" not in m.curves
    assert m.nodes["shirley:jaw_ctrl"]["attrs"]["translateY"] == 0.7


def test_publish_from_maya(tmp_path: Path):
    m = maya(tmp_path)
    m.key("shirley:jaw_ctrl.translateY", 1001, 0.0, in_type="fixed", out_type="fixed")
    m.key(
        "shirley:jaw_ctrl.translateY",
        1015,
        2.0,
        in_type="fixed",
        out_type="fixed",
        in_angle=slope_to_maya_angle(0.1, 30),
        out_angle=slope_to_maya_angle(0.1, 30),
    )
    m.key("shirley:FgBlendShape.mouth_funnel_dl", 1005, 0.5)
    m.key("bob:jaw_ctrl.translateY", 1001, 3.0)
    result = publish.publish(
        MayaScene(m, FakeMel()),
        Layout(str(tmp_path / "show")),
        PublishOptions("sq010", "sh0020", "shirley", {"angry": 1.0}, namespace="shirley"),
    )
    anim = result.capture.anim
    assert [c.name for c in anim.channels] == [
        "jaw_ctrl.translateY",
        "FgBlendShape.mouth_funnel_dl",
    ]
    jaw = anim.channel("jaw_ctrl.translateY")
    assert jaw.keys[1] == Key(1015, 2.0, pytest.approx(0.1), pytest.approx(0.1))
    assert len(jaw.samples) == 30 and jaw.samples[14] == pytest.approx(2.0)
    assert result.capture.warnings == []
    assert result.publish.audio_start_frame == 1001.0 and result.publish.emotion == {"angry": 1}
    # Samples come from Maya's evaluation, one getAttr per frame.
    times = [k["time"] for a, k in m.called("getAttr") if a == ("shirley:jaw_ctrl.translateY",)]
    assert times == list(range(1001, 1031))
