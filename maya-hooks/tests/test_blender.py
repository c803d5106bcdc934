"""The real DCC round trip, in Blender (the `bpy` module, headless): key files the Rust side
writes are pulled onto custom properties and shape keys, and Blender's own F-curve evaluation is
compared with the Rust Hermite evaluation of the same file (`audio2rig keys sample`); takes keyed
in Blender and published by the hook train the networks (`audio2rig train`), whose key file for
new audio (`audio2rig infer`) is pulled back into Blender and checked the same way."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Sequence

import pytest

from audio2rig_hooks import formats, publish, pull
from audio2rig_hooks.curves import evaluate
from audio2rig_hooks.layout import Layout
from audio2rig_hooks.publish import PublishOptions
from audio2rig_hooks.pull import PullOptions
from conftest import FIXTURES, run_audio2rig, write_wav
from test_formats import key_file

bpy = pytest.importorskip("bpy", reason="Blender's bpy module (maya-hooks/requirements-dev.txt)")
from audio2rig_hooks.blender_adapter import AUDIO_PROP, AUDIO_START_PROP, BlenderScene  # noqa: E402

# Blender's F-curves hold float32 and solve x(t) = frame numerically: this close is the same curve.
TOLERANCE = 1e-4


@pytest.fixture
def fresh() -> Any:
    bpy.ops.wm.read_factory_settings(use_empty=True)
    return bpy.context.scene


def rig(name: str, channels: list[str]) -> Any:
    obj = bpy.data.objects.new(name, None)
    bpy.context.scene.collection.objects.link(obj)
    for c in channels:
        obj[c] = 0.0
    return obj


def face_mesh(name: str, targets: list[str]) -> Any:
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata([(0, 0, 0), (1, 0, 0), (0, 1, 0)], [], [(0, 1, 2)])
    obj = bpy.data.objects.new(name, mesh)
    bpy.context.scene.collection.objects.link(obj)
    obj.shape_key_add(name="Basis")
    for t in targets:
        obj.shape_key_add(name=t)
    return obj


def fcurve(owner: Any, data_path: str) -> Any:
    fc = owner.animation_data.action.fcurves.find(data_path)
    assert fc is not None, data_path
    return fc


def rust_samples(path: Path) -> dict[str, Any]:
    return json.loads(run_audio2rig("keys", "sample", path).stdout)


def worst_difference(fc: Any, rust: list[float], start: int) -> float:
    return max(abs(fc.evaluate(start + i) - v) for i, v in enumerate(rust))


def test_rust_key_file_on_custom_properties_matches_the_rust_hermite(fresh: Any, capsys: Any):
    """A key file written by the Rust side (its synthetic shot's keys), pulled onto an object's
    custom properties in the character's namespace."""
    path = FIXTURES / "rust" / "keys.json"
    keys = formats.read_keys(str(path))
    names = [c.name for c in keys.channels]
    obj = rig("sam:face_rig", names)
    rig("other:face_rig", names)  # a second character the pull must leave alone
    fresh.render.fps = int(keys.fps)
    report = pull.pull(BlenderScene(), keys, PullOptions(namespace="sam"))
    assert report.plan.mapping.complete and len(report.plan.curves) == len(names)
    assert bpy.data.objects["other:face_rig"].animation_data is None

    rust = rust_samples(path)
    worst = 0.0
    for c in keys.channels:
        fc = fcurve(obj, f'["{c.name}"]')
        assert len(fc.keyframe_points) == len(c.keys)
        assert all(
            p.handle_left_type == "FREE" and p.interpolation == "BEZIER" for p in fc.keyframe_points
        )
        assert fc.extrapolation == "CONSTANT"
        worst = max(worst, worst_difference(fc, rust["channels"][c.name], keys.start_frame))
        # Between frames too (against the same Hermite in Python).
        for i in range(4 * (keys.end_frame - keys.start_frame)):
            f = keys.start_frame + i / 4
            assert abs(fc.evaluate(f) - evaluate(c.keys, f)) < TOLERANCE
    frames = keys.end_frame - keys.start_frame + 1
    with capsys.disabled():
        print(
            f"\n[blender] {len(names)} channels x {frames} frames: max |Blender - Rust| = "
            f"{worst:.2e}"
        )
    assert worst < TOLERANCE


def test_python_key_file_on_shape_keys_matches_the_rust_hermite(
    fresh: Any, tmp_path: Path, capsys: Any
):
    """Shape keys as the targets, at 30 fps with fractional key frames; the Rust side evaluates
    the file the hook wrote."""
    kf = key_file()
    path = tmp_path / "line.keys.json"
    formats.write_keys(str(path), kf)
    fresh.render.fps = 30
    face = face_mesh("FgBlendShape", ["mouth_funnel_dl"])
    jaw = rig("jaw_ctrl", ["translateY"])
    pull.pull(BlenderScene([face, jaw]), kf, PullOptions())
    rust = rust_samples(path)
    shape = fcurve(face.data.shape_keys, 'key_blocks["mouth_funnel_dl"].value')
    prop = fcurve(jaw, '["translateY"]')
    worst = max(
        worst_difference(shape, rust["channels"]["FgBlendShape.mouth_funnel_dl"], kf.start_frame),
        worst_difference(prop, rust["channels"]["jaw_ctrl.translateY"], kf.start_frame),
    )
    with capsys.disabled():
        print(f"\n[blender] shape keys: max |Blender - Rust| = {worst:.2e}")
    assert worst < TOLERANCE


def test_pull_replaces_only_its_range_and_keeps_the_rest(fresh: Any):
    fresh.render.fps = 30
    obj = rig("jaw_ctrl", ["translateY"])
    for f, v in ((-10, 0.5), (100, 0.25)):
        obj["translateY"] = v
        obj.keyframe_insert('["translateY"]', frame=f)
    kf = key_file()
    scene = BlenderScene([obj])
    snap = scene.snapshot(["jaw_ctrl.translateY"])
    pull.pull(scene, kf, PullOptions(allow_missing=True))
    fc = fcurve(obj, '["translateY"]')
    assert [p.co[0] for p in fc.keyframe_points] == [-10, 3, 100]
    scene.restore(snap)
    assert [tuple(p.co) for p in fc.keyframe_points] == [(-10, 0.5), (100, 0.25)]


def test_pull_onto_a_new_layer_keeps_the_base_action(fresh: Any):
    obj = rig("jaw_ctrl", ["translateY"])
    obj.keyframe_insert('["translateY"]', frame=1)
    base = obj.animation_data.action
    report = pull.pull(
        BlenderScene([obj]), key_file(), PullOptions(mode=pull.LAYER, allow_missing=True)
    )
    assert report.layer == "audio2rig"
    assert obj.animation_data.action.name.startswith("audio2rig")
    assert obj.animation_data.nla_tracks[0].strips[0].action == base


# --- keyed in Blender, published by the hook, trained and inferred by the Rust side -------------


def key_a_take(seed: int, seconds: float, fps: int) -> tuple[Any, Any]:
    """An animator's take in Blender: the jaw opens on each syllable of the synthetic WAV
    (write_wav's 2.5 Hz envelope), the mouth shape follows, the brow moves now and then. Keyed
    with Blender's defaults (auto-clamped Bezier handles)."""
    scene = bpy.context.scene
    scene.render.fps = fps
    scene.frame_start, scene.frame_end = 1, round(seconds * fps)
    obj = rig("bob:face_rig", ["jaw_ctrl.translateY", "brow_ctrl.raise"])
    face = face_mesh("bob:FgBlendShape", ["mouth_funnel_dl"])
    block = face.data.shape_keys.key_blocks["mouth_funnel_dl"]
    syllable = 0.4  # seconds per envelope period
    phase = (seed * 7919) % 97 / 97
    for i in range(int(seconds / syllable)):
        peak = 1 + round((i * syllable + syllable / 4) * fps)
        rest = 1 + round(i * syllable * fps)
        for frame, open_ in ((rest, 0.0), (peak, 0.6 + 0.4 * math.sin(i + phase * 6))):
            obj["jaw_ctrl.translateY"] = open_
            obj.keyframe_insert('["jaw_ctrl.translateY"]', frame=frame)
            block.value = 0.8 * open_
            block.keyframe_insert("value", frame=frame)
        if i % 3 == 0:
            obj["brow_ctrl.raise"] = 0.3 * math.cos(i + seed)
            obj.keyframe_insert('["brow_ctrl.raise"]', frame=peak)
    return obj, face


CHANNELS = ["jaw_ctrl.translateY", "brow_ctrl.raise", "FgBlendShape.mouth_funnel_dl"]


def publish_takes(
    layout: Layout, tmp: Path, shots: Sequence[str], seconds: float
) -> list[publish.PublishResult]:
    """A take per shot keyed in Blender (character bob, 24 fps, frames from 1) with its WAV,
    published by the hook."""
    published = []
    for i, shot in enumerate(shots):
        bpy.ops.wm.read_factory_settings(use_empty=True)
        key_a_take(i, seconds, 24)
        wav = write_wav(tmp / f"{shot}.wav", seconds + 0.1, tone=180 + 20 * i)
        bpy.context.scene[AUDIO_PROP] = str(wav)
        bpy.context.scene[AUDIO_START_PROP] = 1.0
        published.append(
            publish.publish(
                BlenderScene(),
                layout,
                PublishOptions("sq010", shot, "bob", {"happy": 1.0}, namespace="bob"),
            )
        )
    return published


def test_keyed_in_blender_published_and_read_by_the_rust_side(
    fresh: Any, tmp_path: Path, capsys: Any
):
    layout = Layout(str(tmp_path / "show"))
    published = publish_takes(layout, tmp_path, ("sh010", "sh020", "sh030"), seconds=6.0)
    for result in published:
        # Blender's auto-clamped handles sit at one third: its curves are exactly Hermite.
        assert result.capture.warnings == []
        anim = result.capture.anim
        assert [c.name for c in anim.channels] == CHANNELS
        for c in anim.channels:
            dev = max(
                abs(evaluate(c.keys, anim.start_frame + j) - s) for j, s in enumerate(c.samples)
            )
            assert dev < TOLERANCE, (c.name, dev)
    # The eval harness reads them (fits its baselines on two, scores the third) ...
    folders = [r.folder for r in published]
    out = run_audio2rig("eval", "--train", folders[0], folders[1], "--test", folders[2], "--json")
    report = json.loads(out.stdout)
    assert report["channels"] == CHANNELS
    frames_read = report["frames"]
    # ... and the networks train on them (tiny ones: seconds) and key new audio.
    model = tmp_path / "bob.a2r"
    run_audio2rig("train", "--tiny", "--quiet", "--publishes", *folders, "-o", model)
    wav = write_wav(tmp_path / "new_line.wav", 5.0, tone=230)
    inferred = tmp_path / "new_line.keys.json"
    run_audio2rig("infer", "--model", model, "--wav", wav, "-o", inferred, "--start-frame", "1")
    keys = formats.read_keys(str(inferred))
    assert keys.character == "bob" and keys.start_frame == 1
    assert {c.name for c in keys.channels} <= set(CHANNELS)
    assert "jaw_ctrl.translateY" in {c.name for c in keys.channels}

    # The inferred key file pulled back onto the Blender rig the takes were keyed on: Blender's
    # own F-curve evaluation matches the Rust Hermite at every frame.
    face_rig, face = bpy.data.objects["bob:face_rig"], bpy.data.objects["bob:FgBlendShape"]
    pulled = pull.pull(BlenderScene(), keys, PullOptions(namespace="bob"))
    assert pulled.plan.mapping.complete
    rust = rust_samples(inferred)
    worst = 0.0
    for c in keys.channels:
        if c.name.startswith("FgBlendShape."):
            target = c.name.split(".", 1)[1]
            fc = fcurve(face.data.shape_keys, f'key_blocks["{target}"].value')
        else:
            fc = fcurve(face_rig, f'["{c.name}"]')
        # The pull replaced the take's keys inside the new line's range and kept those after it.
        inside = [p for p in fc.keyframe_points if p.co[0] <= keys.end_frame]
        assert len(inside) == len(c.keys)
        worst = max(worst, worst_difference(fc, rust["channels"][c.name], keys.start_frame))
    frames = keys.end_frame - keys.start_frame + 1
    with capsys.disabled():
        print(
            f"\n[blender] eval read {frames_read} frames of a Blender-keyed publish; a model "
            f"trained on 3 such takes keyed {len(keys.channels)} channels x {frames} frames of new "
            f"audio; pulled into Blender: max |Blender - Rust| = {worst:.2e}"
        )
    assert worst < TOLERANCE
