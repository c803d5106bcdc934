"""Sending the shot's sound to the daemon: the WAV and its sidecar in the shot's drop folder, the
sidecar first; and the Maya menu action that does it in the settings' character and manner."""

from __future__ import annotations

import sys
import types
from pathlib import Path

import pytest

from audio2rig_hooks import formats, maya_ui
from audio2rig_hooks.dcc import Sound
from audio2rig_hooks.drop import DropOptions, drop_sound
from audio2rig_hooks.errors import HookError
from audio2rig_hooks.layout import Layout
from conftest import write_wav
from memory_scene import MemoryScene
from test_maya_ui import shot_maya


def scene_with_sound(tmp_path: Path, start: float = 1001.4) -> MemoryScene:
    s = MemoryScene(24.0, (1001, 1048))
    s.sound_ = Sound(str(write_wav(tmp_path / "take 3.wav", 1.5)), start)
    return s


def test_the_sound_and_its_sidecar_go_to_the_shots_drop_folder(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
):
    layout = Layout(str(tmp_path / "show"))
    scene = scene_with_sound(tmp_path)
    copy = formats.copy_atomic
    seen_first: list[bool] = []

    def copy_after_the_sidecar(source: str, dest: str) -> None:
        seen_first.append(Path(dest).with_suffix(".json").is_file())
        copy(source, dest)

    monkeypatch.setattr(formats, "copy_atomic", copy_after_the_sidecar)
    opts = DropOptions("sq010", "sh0020", "shirley", manner="oh", settings={"key_density": 0.5})
    result = drop_sound(scene, layout, opts)
    folder = Path(layout.drop_dir("sq010", "sh0020"))
    assert Path(result.wav) == folder / "take 3.wav" and seen_first == [True]
    assert Path(result.wav).read_bytes() == (tmp_path / "take 3.wav").read_bytes()
    assert formats.read_settings(result.sidecar) == {
        "character": "shirley",
        "manner": "oh",
        "start_frame": 1001,  # the sound's offset, to the nearest frame
        "key_density": 0.5,
    }
    assert "in the manner oh, starting at frame 1001" in result.summary()
    assert sorted(p.name for p in folder.iterdir()) == ["take 3.json", "take 3.wav"]  # no temps


def test_refusals_name_the_problem(tmp_path: Path):
    layout = Layout(str(tmp_path / "show"))
    with pytest.raises(HookError, match="no sound on the timeline"):
        drop_sound(MemoryScene(), layout, DropOptions("sq010", "sh0020", "shirley"))
    scene = scene_with_sound(tmp_path)
    with pytest.raises(HookError, match="drop name .* must be a plain name"):
        drop_sound(scene, layout, DropOptions("sq010", "sh0020", "shirley", name="../x"))
    with pytest.raises(HookError, match="manner must be a non-empty name"):
        opts = DropOptions("sq010", "sh0020", "shirley", settings={"manner": " "})
        drop_sound(scene, layout, opts)
    (tmp_path / "not.wav").write_bytes(b"RIFF not a wave")
    scene.sound_ = Sound(str(tmp_path / "not.wav"), 0.0)
    with pytest.raises(HookError, match="not.wav"):
        drop_sound(scene, layout, DropOptions("sq010", "sh0020", "shirley"))
    assert not Path(layout.drop_dir("sq010", "sh0020")).exists()


def test_the_maya_action_drops_in_the_settings_character_and_manner(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
):
    m = shot_maya(tmp_path)
    m.option_vars["audio2rig_manner"] = "oh"
    maya_ui.drop_shot_sound(m)
    folder = tmp_path / "show" / "sq010" / "sh0020" / "audio2rig" / "in"
    settings = formats.read_settings(str(folder / "line.json"))
    assert settings == {"character": "shirley", "manner": "oh", "start_frame": 1001}
    assert (folder / "line.wav").read_bytes() == (tmp_path / "line.wav").read_bytes()
    (message, *_) = m.widgets("inViewMessage")
    assert "sent line.wav" in message["assistMessage"]
    maya_ui.install_menu(m)
    item = next(w for w in m.widgets("menuItem") if w.get("label") == "Key the Shot's Sound")
    (folder / "line.wav").unlink()
    # Menu items call the actions with no arguments: they find maya.cmds themselves.
    monkeypatch.setitem(sys.modules, "maya", types.SimpleNamespace(cmds=m))
    item["command"]()
    assert (folder / "line.wav").is_file()
