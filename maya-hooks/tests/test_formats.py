"""The JSON formats: reading and writing as the Rust side does, the errors, atomic writes, and the
fixtures each side writes for the other (fixtures/rust/ by `cargo test -p audio2rig`,
fixtures/python/ here; AUDIO2RIG_BLESS=1 rewrites ours after a deliberate change)."""

from __future__ import annotations

import json
import math
import os
import re
from pathlib import Path

import pytest

from audio2rig_hooks import formats, maya_anim
from audio2rig_hooks.audio import wav_seconds
from audio2rig_hooks.curves import Key, evaluate
from audio2rig_hooks.errors import FormatError
from audio2rig_hooks.formats import Anim, AnimChannel, KeyChannel, KeyFile, Publish
from audio2rig_hooks.publish import check_audio_range, verify
from conftest import FIXTURES, write_wav

RUST = FIXTURES / "rust"
PYTHON = FIXTURES / "python"


def small_anim() -> Anim:
    return Anim(
        24.0,
        1001,
        1003,
        [
            AnimChannel("jaw_ctrl.translateY", [Key(1001, 0.0, 0.0, 0.0)], [0.0, 0.013, 0.051]),
            AnimChannel("FgBlendShape.mouth_funnel_dl", [], [0.1, 0.2, 0.3]),
        ],
    )


def key_file(**over: object) -> KeyFile:
    kf = KeyFile(
        fps=30.0,
        start_frame=0,
        end_frame=40,
        character="shirley",
        model_id="m-7f3a",
        model_version=4,
        audio_sha256="ab" * 32,
        channels=[
            KeyChannel(
                "FgBlendShape.mouth_funnel_dl",
                "mouth",
                [Key(0, 0.0, 0.0, 0.0), Key(12, 0.31, 0.02, -0.0375), Key(17.5, 0.12, 0, 0)],
            ),
            KeyChannel("jaw_ctrl.translateY", "mouth", [Key(3, -1.25, 0.5, 0.5)]),
        ],
        settings={"emotion": {"happy": 0.7, "sad": 0.3}},
    )
    for k, v in over.items():
        setattr(kf, k, v)
    return kf


def test_anim_round_trip_and_layout():
    data = formats.anim_to_bytes(small_anim())
    doc = json.loads(data)
    assert list(doc)[:2] == ["format", "version"]
    assert doc["format"] == "audio2rig-anim" and doc["version"] == 1
    # An empty list is an absent field; compact, one line.
    assert "keys" not in doc["channels"][1]
    assert data.count(b"\n") == 1
    assert formats.anim_from_str(data) == small_anim()


def test_keys_and_publish_round_trip():
    kf = key_file()
    assert formats.keys_from_str(formats.keys_to_bytes(kf)) == kf
    p = Publish(
        "shirley",
        "sq010",
        "sh0020",
        3,
        "anim.json",
        None,
        1001.0,
        {"happy": 1.0},
        {"anim.json": "0" * 64},
        "2026-03-01T14:05:09Z",
    )
    assert formats.publish_from_str(formats.publish_to_bytes(p)) == p
    p.manner = "pucker"
    assert formats.publish_from_str(formats.publish_to_bytes(p)) == p


def test_key_file_notes_round_trip_and_are_bounded():
    kf = key_file(notes=['keyed in the cast\'s default manner "pucker"'])
    assert formats.keys_from_str(formats.keys_to_bytes(kf)) == kf
    assert b'"notes"' not in formats.keys_to_bytes(key_file())  # optional: left out when none
    for notes, message in [
        ([" "], "notes[0] is empty"),
        (["ok", "x" * (formats.MAX_NOTE_CHARS + 1)], "notes[1] is empty or longer than 1000"),
        (["n"] * (formats.MAX_NOTES + 1), "33 notes, more than the 32 allowed"),
    ]:
        doc = json.loads(formats.keys_to_bytes(key_file()))
        doc["notes"] = notes
        with pytest.raises(FormatError, match=re.escape(message)):
            formats.keys_from_str(json.dumps(doc), "k.json")
    doc["notes"] = "one note"
    with pytest.raises(FormatError, match="notes: expected a list of strings"):
        formats.keys_from_str(json.dumps(doc), "k.json")


def test_unknown_fields_are_ignored():
    doc = json.loads(formats.keys_to_bytes(key_file()))
    doc["future_field"] = {"x": 1}
    doc["channels"][0]["extra"] = True
    doc["channels"][0]["keys"][0]["weight"] = 3
    assert formats.keys_from_str(json.dumps(doc)) == key_file()


@pytest.mark.parametrize(
    "mutate, message",
    [
        (lambda d: d.pop("format"), 'missing "format" (expected "audio2rig-anim")'),
        (lambda d: d.update(format="audio2rig-keys"), "this is an audio2rig-keys file"),
        (lambda d: d.update(version=2), "version 2 was written by a newer audio2rig"),
        (lambda d: d.pop("version"), 'missing "version"'),
        (
            lambda d: d["channels"][0]["samples"].pop(),
            "has 2 samples, but frames 1001..=1003 are 3",
        ),
        (lambda d: d["channels"][0].update(name="shirley:jaw.ty"), "has a namespace"),
        (lambda d: d["channels"][0].update(name="jaw"), "not of the form node.attribute"),
        (lambda d: d["channels"][1].update(name="jaw_ctrl.translateY"), "appears twice"),
        (lambda d: d["channels"][0]["samples"].__setitem__(1, "x"), "channels[0].samples[1]"),
        (lambda d: d.update(start_frame=1001.5), "start_frame: expected an integer"),
        (lambda d: d["channels"][1].pop("samples"), "has neither keys nor samples"),
    ],
)
def test_bad_anim_files_are_refused_with_the_reason(mutate, message):
    doc = json.loads(formats.anim_to_bytes(small_anim()))
    mutate(doc)
    with pytest.raises(FormatError) as e:
        formats.anim_from_str(json.dumps(doc), "/show/sq010/anim.json")
    assert message in str(e.value)
    assert str(e.value).startswith("/show/sq010/anim.json: ")


def test_non_finite_numbers_are_refused():
    text = formats.anim_to_bytes(small_anim()).decode()
    for bad in ("NaN", "Infinity", "1e400"):
        with pytest.raises(FormatError, match="samples|number"):
            formats.anim_from_str(text.replace("0.013", bad), "a.json")
    with pytest.raises(FormatError, match="not valid JSON"):
        formats.anim_from_str("{not json", "a.json")


def test_keys_must_be_in_frame_order():
    kf = key_file()
    kf.channels[0].keys = [Key(5, 0), Key(5, 1)]
    with pytest.raises(FormatError, match="both at frame 5"):
        formats.keys_to_bytes(kf)
    kf.channels[0].keys = [Key(5, 0), Key(4, 1)]
    with pytest.raises(FormatError, match="out of frame order"):
        formats.keys_to_bytes(kf)


def test_writers_are_atomic(tmp_path: Path):
    path = tmp_path / "anim.json"
    formats.write_anim(str(path), small_anim())
    before = path.read_bytes()
    bad = small_anim()
    bad.channels[0].samples = [0.0]
    with pytest.raises(FormatError) as e:
        formats.write_anim(str(path), bad)
    assert str(path) in str(e.value) and "refusing to write" in str(e.value)
    assert path.read_bytes() == before
    assert sorted(os.listdir(tmp_path)) == ["anim.json"]  # no temp files left behind
    with pytest.raises(FormatError, match="cannot write"):
        formats.write_anim(str(tmp_path / "missing" / "anim.json"), small_anim())


def test_settings_sidecar():
    s = {
        "emotion": [{"frame": 0, "weights": {"happy": 1.0}}, {"frame": 48, "weights": {"sad": 1}}],
        "filters": {"tangent": "clamped", "rate": 2},
        "key_density": 0.5,
    }
    assert formats.settings_from_str(formats.settings_to_bytes(s)) == s
    for bad, why in [
        ({"key_density": 0}, "key_density"),
        ({"filters": {"rate": 0}}, "rate"),
        ({"emotion": {"sad": -1}}, "negative"),
        ({"filters": {"tangent": "bouncy"}}, "tangent"),
    ]:
        with pytest.raises(FormatError, match=why):
            formats.settings_to_bytes(bad)


# --- the other side's files ---------------------------------------------------------------------


def test_reads_the_rust_fixture():
    """Files the Rust writers produced (a synthetic shot): the publish verifies, and the key file,
    its .anim export and its per-frame samples all describe the same curves."""
    pub = verify(str(RUST))
    anim = formats.read_anim(str(RUST / pub.anim))
    check_audio_range(anim, pub.audio_start_frame, wav_seconds(str(RUST / "audio.wav")), "wav")
    assert anim.fps == 24.0 and anim.start_frame == 1001
    kf = formats.read_keys(str(RUST / "keys.json"))
    assert [c.name for c in kf.channels] == [c.name for c in anim.channels]
    # The optional fields: the key file takes the units and curve types of the publish.
    assert anim.units == kf.units == {"linear": "cm", "angular": "deg"}
    assert kf.curve_types == anim.curve_types
    assert kf.curve_types["jaw_ctrl.translateY"] == "animCurveTL"
    assert kf.curve_types["head_ctrl.rotateY"] == "animCurveTA"
    assert kf.result_version == 1 and "happy" in kf.emotions
    assert kf.notes == ["synthetic fixture: no model made these keys"]
    for c in anim.channels:
        assert c.keys == kf.channel(c.name).keys
        # The anim's samples are the curve the keys describe (the reduction rule within 0.02).
        worst = max(
            abs(evaluate(c.keys, anim.start_frame + i) - s) for i, s in enumerate(c.samples)
        )
        assert worst <= 0.02 + 1e-9, c.name

    # keys.samples.json: Rust's Hermite at every frame, against ours.
    samples = json.loads((RUST / "keys.samples.json").read_text())
    assert samples["start_frame"] == kf.start_frame and samples["end_frame"] == kf.end_frame
    for c in kf.channels:
        rust = samples["channels"][c.name]
        assert len(rust) == kf.end_frame - kf.start_frame + 1
        for i, v in enumerate(rust):
            assert evaluate(c.keys, kf.start_frame + i) == pytest.approx(v, abs=1e-12)

    # keys.anim parses back (strictly, in the plug-in's layout) to the key file's keys.
    parsed = maya_anim.parse((RUST / "keys.anim").read_text(), "keys.anim", strict=True)
    assert parsed.fps == kf.fps
    assert [c.channel for c in parsed.curves] == [c.name for c in kf.channels]
    outputs = {"animCurveTL": "linear", "animCurveTA": "angular", "animCurveTU": "unitless"}
    for curve, channel in zip(parsed.curves, kf.channels):
        assert curve.output == outputs[kf.curve_types[channel.name]]
        got = maya_anim.curve_keys(curve, parsed)
        assert len(got) == len(channel.keys)
        for g, want in zip(got, channel.keys):
            assert g.frame == want.frame and g.value == pytest.approx(want.value, abs=1e-12)
            assert g.in_slope == pytest.approx(want.in_slope, abs=1e-9)
            assert g.out_slope == pytest.approx(want.out_slope, abs=1e-9)


def make_python_fixture(out: Path) -> None:
    """The hooks' side of the exchange: what `reads_the_python_fixture` in the Rust side's
    daemon/src/commands/keys.rs checks. Deterministic, so the committed copy can be compared."""
    out.mkdir(parents=True, exist_ok=True)
    fps, start, end = 25.0, 101, 150
    jaw_keys = [
        Key(101, 0.0, 0.0, 0.0),
        Key(112, 1.5, 0.05, 0.05),
        Key(125, -0.25, 0, -0.1),
        Key(150, 0.5, 0.0, 0.0),
    ]
    jaw = AnimChannel(
        "jaw_ctrl.translateY", jaw_keys, [evaluate(jaw_keys, f) for f in range(start, end + 1)]
    )
    funnel = AnimChannel(
        "FgBlendShape.mouth_funnel_dl",
        [],
        [round(0.5 + 0.5 * math.sin(i / 4), 6) for i in range(end - start + 1)],
    )
    anim = Anim(
        fps,
        start,
        end,
        [jaw, funnel],
        {"linear": "m", "angular": "deg"},
        {"jaw_ctrl.translateY": "animCurveTL", "FgBlendShape.mouth_funnel_dl": "animCurveTU"},
    )
    formats.write_anim(str(out / "anim.json"), anim)
    write_wav(out / "audio.wav", 2.0)
    pub = Publish(
        "blender_bob",
        "sq020",
        "sh030",
        1,
        "anim.json",
        "audio.wav",
        float(start),
        {"happy": 0.8, "sad": 0.2},
        {f: formats.sha256_file(str(out / f)) for f in ("anim.json", "audio.wav")},
        "2026-02-03T04:05:06Z",
        manner="funnel",
    )
    formats.write_publish(str(out / "publish.json"), pub)
    formats.write_keys(
        str(out / "keys.json"),
        key_file(
            units={"linear": "m", "angular": "deg"},
            curve_types={"jaw_ctrl.translateY": "animCurveTL"},
            emotions=["happy", "sad"],
            result_version=3,
        ),
    )
    formats.write_settings(
        str(out / "settings.json"),
        {
            "character": "blender_bob",
            "emotion": [
                {"frame": 0, "weights": {"happy": 1.0}},
                {"frame": 48, "weights": {"sad": 0.8, "angry": 0.2}},
            ],
            "filters": {"value": {"gain": 1.2, "threshold": 0.01}, "tangent": "clamped", "rate": 2},
            "smooth": {"mouth": 1.0},
            "key_density": 0.5,
            "start_frame": 1001,
        },
    )


PYTHON_FILES = ("anim.json", "audio.wav", "publish.json", "keys.json", "settings.json")


def test_the_python_fixture_for_the_rust_side_is_current(tmp_path: Path):
    if os.environ.get("AUDIO2RIG_BLESS"):
        make_python_fixture(PYTHON)
    make_python_fixture(tmp_path)
    for f in PYTHON_FILES:
        assert (tmp_path / f).read_bytes() == (PYTHON / f).read_bytes(), (
            f"{PYTHON / f} differs from what the hooks write now; if deliberate, rerun with "
            "AUDIO2RIG_BLESS=1 (then cargo test -p audio2rig reads it)"
        )
    # And it reads back here too.
    verify(str(PYTHON))
    assert formats.read_keys(str(PYTHON / "keys.json")).result_version == 3


def test_units_and_curve_types_are_optional_and_checked(tmp_path: Path):
    """Older files without them read as before; with them, Maya's names for the file's
    channels (the Rust side checks the same)."""
    anim = small_anim()
    assert anim.units is None and anim.curve_types == {}
    back = formats.anim_from_str(formats.anim_to_bytes(anim))
    assert back.units is None and b'"units"' not in formats.anim_to_bytes(anim)
    anim.units = {"linear": "in", "angular": "rad"}
    anim.curve_types = {anim.channels[0].name: "animCurveTL"}
    back = formats.anim_from_str(formats.anim_to_bytes(anim))
    assert back.units == anim.units and back.curve_types == anim.curve_types
    anim.units = {"linear": "furlong", "angular": "deg"}
    with pytest.raises(FormatError, match="units.linear .furlong"):
        formats.anim_to_bytes(anim)
    anim.units = None
    anim.curve_types = {"nope.x": "animCurveTU"}
    with pytest.raises(FormatError, match="curve_types names .nope.x."):
        formats.anim_to_bytes(anim)
    kf = key_file(result_version=0)
    with pytest.raises(FormatError, match="result_version must be 1"):
        formats.keys_to_bytes(kf)
    assert formats.settings_problems({"start_frame": 1001.5}) is not None
    assert formats.settings_problems({"start_frame": 1001}) is None
