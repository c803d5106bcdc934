"""Publishing: what is captured off the scene, and the atomic publish folder (files first,
publish.json with their sha256 last, immutable versions, nothing left behind on failure)."""

from __future__ import annotations

import json
import os
import threading
from pathlib import Path

import pytest

from audio2rig_hooks import formats, publish
from audio2rig_hooks.curves import Key
from audio2rig_hooks.dcc import Sound
from audio2rig_hooks.errors import FormatError, HookError
from audio2rig_hooks.layout import Layout, find_results, result_versions
from audio2rig_hooks.publish import PublishOptions
from conftest import write_wav
from memory_scene import MemoryScene


def scene(tmp_path: Path, seconds: float = 2.0) -> MemoryScene:
    """A 24 fps shot 1001..1048 with a namespaced character and a sound starting at 1001."""
    s = MemoryScene(24.0, (1001, 1048))
    s.add(
        "shirley:jaw_ctrl.translateY",
        [Key(995, 0.0), Key(1001, 0.0, 0, 0.1), Key(1012, 1.0, 0, 0), Key(1030, 0.2, -0.05, 0)],
    )
    s.add("shirley:brow_ctrl.raise", [Key(1010, 0.5, 0.01, 0.01)])
    s.add("shirley:brow_ctrl.unused", value=3.0)  # not animated: not published
    s.add("bob:jaw_ctrl.translateY", [Key(1001, 9.0)])
    s.sound_ = Sound(str(write_wav(tmp_path / "line.wav", seconds)), 1001.0)
    return s


def opts(**over: object) -> PublishOptions:
    o = PublishOptions(
        seq="sq010",
        shot="sh0020",
        character="shirley",
        namespace="shirley",
        emotion={"happy": 0.75, "sad": 0.25},
    )
    for k, v in over.items():
        setattr(o, k, v)
    return o


def test_capture_reads_keys_in_range_and_samples_every_frame(tmp_path: Path):
    cap = publish.capture(scene(tmp_path), opts())
    anim = cap.anim
    assert (anim.fps, anim.start_frame, anim.end_frame) == (24.0, 1001, 1048)
    assert [c.name for c in anim.channels] == ["jaw_ctrl.translateY", "brow_ctrl.raise"]
    jaw = anim.channel("jaw_ctrl.translateY")
    assert [k.frame for k in jaw.keys] == [1001, 1012, 1030]  # 995 is outside the shot
    assert len(jaw.samples) == 48 and jaw.samples[11] == 1.0
    assert cap.static == ["brow_ctrl.unused"]
    assert cap.warnings == []


def test_capture_reports_what_the_keys_cannot_carry(tmp_path: Path):
    s = scene(tmp_path)
    s.notes["shirley:jaw_ctrl.translateY"] = ["weighted tangents: 1 of 3 segments ..."]
    # A scene whose evaluation is not the keys' Hermite (e.g. weighted tangents in Maya).
    real = s.sample
    s.sample = lambda plug, a, b: [
        v + (0.01 if plug.endswith("translateY") else 0) for v in real(plug, a, b)
    ]
    cap = publish.capture(s, opts())
    assert any("weighted tangents" in w for w in cap.warnings)
    assert any(
        "jaw_ctrl.translateY: its keys' Hermite curve differs from the scene's by up to 0.01" in w
        for w in cap.warnings
    )


def test_capture_needs_controllers(tmp_path: Path):
    with pytest.raises(HookError, match="which controllers"):
        publish.capture(scene(tmp_path), opts(namespace=None))
    with pytest.raises(HookError, match="no controllers match patterns face_\\*"):
        publish.capture(scene(tmp_path), opts(patterns=["face_*"]))


def test_publish_writes_a_complete_version(tmp_path: Path):
    layout = Layout(str(tmp_path / "show"))
    result = publish.publish(scene(tmp_path), layout, opts())
    folder = Path(result.folder)
    assert folder == tmp_path / "show/sq010/sh0020/publish/anim/shirley/v001"
    assert sorted(os.listdir(folder)) == ["anim.json", "audio.wav", "publish.json"]
    pub = publish.verify(str(folder))
    assert pub.emotion == {"happy": 0.75, "sad": 0.25}
    assert pub.manner is None
    assert (pub.audio, pub.audio_start_frame, pub.publish_version) == ("audio.wav", 1001.0, 1)
    assert formats.read_anim(str(folder / "anim.json")) == result.capture.anim
    assert (folder / "audio.wav").read_bytes() == (tmp_path / "line.wav").read_bytes()
    assert "v001: 2 channels, 4 keys, frames 1001..1048" in result.summary()
    # The next one is v002; versions are never overwritten.
    again = publish.publish(scene(tmp_path), layout, opts())
    assert again.folder.endswith("v002")
    with pytest.raises(HookError, match="already published"):
        publish.publish(scene(tmp_path), layout, opts(version=1))
    assert layout.complete_versions("sq010", "sh0020", "shirley") == [1, 2]


def test_publish_records_the_manner(tmp_path: Path):
    layout = Layout(str(tmp_path / "show"))
    folder = publish.publish(scene(tmp_path), layout, opts(manner="funnel")).folder
    assert publish.verify(folder).manner == "funnel"
    assert json.loads(Path(folder, "publish.json").read_text())["manner"] == "funnel"
    with pytest.raises(HookError, match="manner"):
        publish.publish(scene(tmp_path), layout, opts(manner="a/b"))
    assert layout.complete_versions("sq010", "sh0020", "shirley") == [1]


def test_publish_json_is_written_last(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    order: list[str] = []
    real_write, real_copy = formats.write_atomic, formats.copy_atomic

    def write(path: str, data: bytes) -> None:
        # Whoever sees publish.json must see the other files complete.
        if path.endswith("publish.json"):
            folder = os.path.dirname(path)
            assert sorted(os.listdir(folder)) == ["anim.json", "audio.wav"]
            doc = json.loads(data)
            for name, sha in doc["files"].items():
                assert formats.sha256_file(os.path.join(folder, name)) == sha
        order.append(os.path.basename(path))
        real_write(path, data)

    def copy(src: str, dest: str) -> None:
        order.append(os.path.basename(dest))
        real_copy(src, dest)

    monkeypatch.setattr(formats, "write_atomic", write)
    monkeypatch.setattr(formats, "copy_atomic", copy)
    publish.publish(scene(tmp_path), Layout(str(tmp_path / "show")), opts())
    assert order == ["anim.json", "audio.wav", "publish.json"]


def test_a_failed_publish_leaves_nothing(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    def broken(src: str, dest: str) -> None:
        raise FormatError(dest, "cannot write: No space left on device")

    monkeypatch.setattr(formats, "copy_atomic", broken)
    layout = Layout(str(tmp_path / "show"))
    with pytest.raises(FormatError, match="No space left"):
        publish.publish(scene(tmp_path), layout, opts())
    assert layout.versions("sq010", "sh0020", "shirley") == []


def test_incomplete_versions_are_not_reused(tmp_path: Path):
    layout = Layout(str(tmp_path / "show"))
    os.makedirs(layout.publish_dir("sq010", "sh0020", "shirley", 1))  # someone is writing v001
    assert publish.publish(scene(tmp_path), layout, opts()).folder.endswith("v002")
    with pytest.raises(HookError, match="incomplete"):
        publish.publish(scene(tmp_path), layout, opts(version=1))


def test_concurrent_publishers_get_different_versions(tmp_path: Path):
    layout = Layout(str(tmp_path / "show"))
    folders: list[str] = []
    errors: list[BaseException] = []
    scenes = [scene(tmp_path) for _ in range(4)]  # built first: they share one WAV

    def run(s: MemoryScene) -> None:
        try:
            folders.append(publish.publish(s, layout, opts()).folder)
        except BaseException as e:  # pragma: no cover - reported below
            errors.append(e)

    threads = [threading.Thread(target=run, args=(s,)) for s in scenes]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors
    assert sorted(os.path.basename(f) for f in folders) == ["v001", "v002", "v003", "v004"]


def test_audio_must_cover_the_frames(tmp_path: Path):
    layout = Layout(str(tmp_path / "show"))
    short = scene(tmp_path, seconds=1.0)
    with pytest.raises(FormatError, match="runs past the end of the audio"):
        publish.publish(short, layout, opts())
    late = scene(tmp_path)
    late.sound_ = Sound(late.sound_.path, 1010.0)
    with pytest.raises(FormatError, match="starts before the audio"):
        publish.publish(late, layout, opts())
    assert not (tmp_path / "show").exists() or layout.versions("sq010", "sh0020", "shirley") == []


def test_no_sound_is_refused_unless_asked_for(tmp_path: Path):
    s = scene(tmp_path)
    s.sound_ = None
    layout = Layout(str(tmp_path / "show"))
    with pytest.raises(HookError, match="no sound on the timeline"):
        publish.publish(s, layout, opts())
    result = publish.publish(s, layout, opts(allow_no_audio=True))
    assert result.publish.audio is None and "audio.wav" not in result.publish.files
    assert "no audio" in result.summary()


def test_bad_names_are_refused(tmp_path: Path):
    with pytest.raises(HookError, match="plain name"):
        publish.publish(scene(tmp_path), Layout(str(tmp_path)), opts(shot="sh/0020"))
    with pytest.raises(HookError, match="negative"):
        publish.publish(scene(tmp_path), Layout(str(tmp_path)), opts(emotion={"sad": -1}))


def test_layout_patterns_and_shot_of(tmp_path: Path):
    layout = Layout(str(tmp_path), publish="shows/{seq}_{shot}/anim/{character}/take{version}")
    assert layout.publish_dir("a", "b", "c", 7).endswith("shows/a_b/anim/c/take007")
    assert layout.shot_of(str(tmp_path / "shows/sq1_sh2/maya/scene.ma")) == ("sq1", "sh2")
    assert layout.shot_of("/elsewhere/x.ma") is None
    default = Layout(str(tmp_path))
    assert default.shot_of(str(tmp_path / "sq010/sh0020/maya/anim_v003.ma")) == ("sq010", "sh0020")
    with pytest.raises(HookError, match="last folder"):
        Layout(str(tmp_path), publish="{seq}/v{version}/{shot}")


def test_find_results_newest_first_with_failures(tmp_path: Path):
    layout = Layout(str(tmp_path))
    out = Path(layout.result_dir("sq010", "sh0020"))
    out.mkdir(parents=True)
    (out / "a.keys.json").write_text("{}")
    (out / "b.keys.json").write_text("{}")
    (out / "b.error.json").write_text('{"error": "model not trained"}')
    os.utime(out / "a.keys.json", (1000, 1000))
    os.utime(out / "b.keys.json", (2000, 2000))
    os.utime(out / "b.error.json", (3000, 3000))
    # Older versions of a result are not results of their own.
    (out / "a.v001.keys.json").write_text("{}")
    (out / "a.v002.keys.json").write_text("{}")
    results = find_results(layout, "sq010", "sh0020")
    assert [r.name for r in results] == ["b", "a"]
    assert results[0].error_path and not results[1].error_path
    assert find_results(layout, "sq010", "nope") == []
    assert list(result_versions(str(out), "a")) == [1, 2]
    assert result_versions(str(out), "b") == {}
