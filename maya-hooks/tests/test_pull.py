"""Pulling a key file onto a scene: mapping, frame offsets and rates, replace vs layer, one undo."""

from __future__ import annotations

from pathlib import Path

import pytest

from audio2rig_hooks import formats, pull
from audio2rig_hooks.curves import Key, evaluate
from audio2rig_hooks.errors import HookError, MappingError
from audio2rig_hooks.layout import Layout
from audio2rig_hooks.pull import PullOptions
from memory_scene import MemoryScene
from test_formats import key_file


def rig() -> MemoryScene:
    s = MemoryScene(30.0, (1, 200))
    s.add("shirley:FgBlendShape.mouth_funnel_dl", [Key(0, 0.9), Key(100, 0.9)])
    s.add("shirley:jaw_ctrl.translateY", value=0.5)
    s.add("bob:jaw_ctrl.translateY", value=0.0)
    return s


def test_pull_replaces_the_keys_in_the_range_in_one_undo_chunk():
    s = rig()
    report = pull.pull(s, key_file(), PullOptions(namespace="shirley"))
    assert s.undo_log == ["audio2rig pull"] and s.changes_with_undo == 2
    funnel = s.keys["shirley:FgBlendShape.mouth_funnel_dl"]
    # The file covers 0..40: the old key at 0 is replaced, the one at 100 stays.
    assert [k.frame for k in funnel] == [0, 12, 17.5, 100]
    assert funnel[1] == Key(12, 0.31, 0.02, -0.0375)
    assert s.keys["shirley:jaw_ctrl.translateY"] == [Key(3, -1.25, 0.5, 0.5)]
    assert "bob:jaw_ctrl.translateY" not in s.keys
    assert report.summary().startswith("set 4 keys on 2 channels, frames 0..40")


def test_missing_controllers_refuse_the_pull_or_are_listed():
    s = rig()
    del s.values["shirley:jaw_ctrl.translateY"]
    with pytest.raises(MappingError, match="jaw_ctrl.translateY: no such controller"):
        pull.pull(s, key_file(), PullOptions(namespace="shirley"))
    assert s.undo_log == []  # nothing was touched
    report = pull.pull(s, key_file(), PullOptions(namespace="shirley", allow_missing=True))
    assert report.missing == ["jaw_ctrl.translateY"]
    assert "not set: jaw_ctrl.translateY: no such controller in the scene" in report.summary()


def test_the_key_files_notes_reach_the_pull_summary():
    note = 'keyed in the cast\'s default manner "pucker", as nothing named a manner'
    report = pull.pull(rig(), key_file(notes=[note]), PullOptions(namespace="shirley"))
    assert f"  note: {note}" in report.summary().splitlines()
    assert "note:" not in pull.pull(rig(), key_file(), PullOptions(namespace="shirley")).summary()


def test_two_characters_without_a_namespace_is_ambiguous():
    with pytest.raises(MappingError, match="matches 2 controllers"):
        pull.pull(rig(), key_file(), PullOptions())


def test_align_to_the_sound_and_retime_to_the_scene_rate():
    s = rig()
    s._fps = 24.0  # the file is at 30 fps
    p = pull.plan(key_file(), list(s.values), 24.0, PullOptions(namespace="shirley", align_to=1001))
    keys = p.curves["shirley:FgBlendShape.mouth_funnel_dl"]
    assert [k.frame for k in keys] == [1001, 1001 + 12 * 0.8, 1001 + 17.5 * 0.8]
    assert keys[1].out_slope == pytest.approx(-0.0375 / 0.8)
    assert (p.start, p.end) == (1001, 1033)
    assert any("retimed from 30 to 24 fps" in n for n in p.notes)
    # Same curve in seconds.
    src = key_file().channels[0].keys
    for sec in (0.1, 0.45, 0.52):
        assert evaluate(keys, 1001 + sec * 24) == pytest.approx(evaluate(src, sec * 30))


def test_pull_onto_a_new_layer():
    s = rig()
    report = pull.pull(
        s, key_file(), PullOptions(namespace="shirley", mode=pull.LAYER, layer_name="a2r_take1")
    )
    assert report.layer == "a2r_take1"
    assert s.layers["a2r_take1"]["shirley:jaw_ctrl.translateY"] == [Key(3, -1.25, 0.5, 0.5)]
    # The base animation is untouched.
    assert [k.frame for k in s.keys["shirley:FgBlendShape.mouth_funnel_dl"]] == [0, 100]
    with pytest.raises(HookError, match="unknown pull mode"):
        pull.pull(s, key_file(), PullOptions(namespace="shirley", mode="merge"))


def test_latest_result_of_the_shot(tmp_path: Path):
    layout = Layout(str(tmp_path))
    with pytest.raises(HookError, match="no results for sq010/sh0020"):
        pull.latest_result(layout, "sq010", "sh0020")
    out = Path(layout.result_dir("sq010", "sh0020"))
    out.mkdir(parents=True)
    formats.write_keys(str(out / "line1.keys.json"), key_file())
    assert pull.latest_result(layout, "sq010", "sh0020") == key_file()
    (out / "line2.error.json").write_text('{"error": "no active model for shirley"}')
    with pytest.raises(HookError, match="line2 failed: no active model for shirley"):
        pull.latest_result(layout, "sq010", "sh0020")
