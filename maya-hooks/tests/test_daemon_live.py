"""The hooks against the real daemon (`audio2rig daemon`, on a free loopback port): takes keyed
in Blender and published by the hook make its first model; live preview in Blender asks its
`POST /preview` and shows the keys, Cancel restores; the scene's sound dropped by the hook is keyed
for the sidecar's character from the sound's frame, and its result is found through
`GET /results` and pulled."""

from __future__ import annotations

import json
import os
import queue
import signal
import subprocess
import threading
import time
from pathlib import Path
from typing import Any

import pytest

from audio2rig_hooks import formats, pull
from audio2rig_hooks.drop import DropOptions, drop_sound
from audio2rig_hooks.errors import DaemonError
from audio2rig_hooks.layout import Layout
from audio2rig_hooks.preview import DaemonClient, PreviewSession, preview_settings
from audio2rig_hooks.pull import PullOptions
from conftest import audio2rig_binary, run_audio2rig, write_wav

bpy = pytest.importorskip("bpy", reason="Blender's bpy module (maya-hooks/requirements-dev.txt)")
from audio2rig_hooks.blender_adapter import (  # noqa: E402
    AUDIO_PROP,
    AUDIO_START_PROP,
    BlenderScene,
)
from test_blender import TOLERANCE, face_mesh, fcurve, publish_takes, rig  # noqa: E402

CONFIG = """roots = ["show"]
database = "audio2rig.db"
shutdown_timeout = "10s"

[watcher]
settle = "300ms"
reconcile_interval = "3s"

[characters.bob]
fps = 24.0

[training]
quiet_period = "800ms"
min_shots = 2
effort = "quick"

[api]
address = "127.0.0.1:0"
"""


class Daemon:
    """`audio2rig daemon` as a child process; `url` is its API once it said where it listens."""

    def __init__(self, config: Path) -> None:
        self.proc = subprocess.Popen(
            [str(audio2rig_binary()), "daemon", "--config", str(config)],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        self.log: list[str] = []
        found: queue.Queue[str] = queue.Queue()

        def read() -> None:
            assert self.proc.stdout is not None
            for line in self.proc.stdout:
                self.log.append(line)
                if "API on http://" in line:
                    found.put(line.split("API on ", 1)[1].strip())

        threading.Thread(target=read, daemon=True).start()
        try:
            self.url = found.get(timeout=60)
        except queue.Empty:
            self.stop()
            raise AssertionError(
                "the daemon did not say where its API is:\n" + self.text()
            ) from None
        self.client = DaemonClient(self.url, timeout=60)

    def text(self) -> str:
        return "".join(self.log[-80:])

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


def wait_for(what: str, timeout: float, daemon: Daemon, done: Any) -> Any:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        result = done()
        if result:
            return result
        time.sleep(0.5)
    raise AssertionError(f"timed out waiting for {what}; the daemon's log:\n{daemon.text()}")


def test_preview_and_pull_through_the_real_daemon(tmp_path: Path, capsys: Any):
    layout = Layout(str(tmp_path / "show"))
    publish_takes(layout, tmp_path, ("sh010", "sh020"), seconds=6.0)
    (tmp_path / "daemon.toml").write_text(CONFIG)
    daemon = Daemon(tmp_path / "daemon.toml")
    try:
        line = write_wav(tmp_path / "show" / "sq010" / "sh010" / "line.wav", 3.0, tone=210)

        def first_preview() -> Any:
            try:
                return daemon.client.preview(wav=str(line), settings={"key_density": 1.0})
            except DaemonError as e:
                if ": 503 " in str(e):  # no model yet
                    return None
                raise

        keys = wait_for("a first model", 240, daemon, first_preview)
        assert keys.character == "bob"  # the shot's only published character

        # Live preview in Blender: each update re-keys the rig; Cancel restores it.
        bpy.ops.wm.read_factory_settings(use_empty=True)
        bpy.context.scene.render.fps = 24
        obj = rig("bob:face_rig", ["jaw_ctrl.translateY", "brow_ctrl.raise"])
        face = face_mesh("bob:FgBlendShape", ["mouth_funnel_dl"])
        obj["jaw_ctrl.translateY"] = 0.25
        obj.keyframe_insert('["jaw_ctrl.translateY"]', frame=1)
        scene = BlenderScene()
        session = PreviewSession(
            scene, daemon.client, str(line), PullOptions(namespace="bob", align_to=1)
        )
        for happy in (0.0, 1.0):
            p = session.update(preview_settings(emotion={"happy": happy}, key_density=1.0))
        assert p.mapping.complete
        answer = tmp_path / "answer.keys.json"
        last = daemon.client.preview(
            wav=str(line), settings=preview_settings(emotion={"happy": 1.0}, key_density=1.0)
        )
        formats.write_keys(str(answer), last)
        rust = json.loads(run_audio2rig("keys", "sample", answer).stdout)
        jaw = fcurve(obj, '["jaw_ctrl.translateY"]')
        shape = fcurve(face.data.shape_keys, 'key_blocks["mouth_funnel_dl"].value')
        worst = 0.0
        for name, fc in (("jaw_ctrl.translateY", jaw), ("FgBlendShape.mouth_funnel_dl", shape)):
            for i, v in enumerate(rust["channels"][name]):
                # The preview's keys start at the sound's frame (1) where the file says 0.
                worst = max(worst, abs(fc.evaluate(1 + i - last.start_frame) - v))
        with capsys.disabled():
            print(f"\n[daemon] live preview in Blender: max |Blender - Rust| = {worst:.2e}")
        assert worst < TOLERANCE
        session.cancel()
        assert [tuple(k.co) for k in jaw.keyframe_points] == [(1.0, 0.25)]

        # A drop by the hook (the scene's sound, from frame 7): the daemon keys it; the hook
        # finds the result through the API and pulls it.
        bpy.context.scene[AUDIO_PROP] = str(write_wav(tmp_path / "take2.wav", 2.0, tone=190))
        bpy.context.scene[AUDIO_START_PROP] = 7
        sent = drop_sound(BlenderScene(), layout, DropOptions("sq010", "sh020", "bob"))
        assert sent.wav == os.path.join(layout.drop_dir("sq010", "sh020"), "take2.wav")
        results = wait_for(
            "take2's key file",
            120,
            daemon,
            lambda: [r for r in daemon.client.results("sq010", "sh020") if r.keys_path],
        )
        assert results[0].name == "take2"
        remote = Layout(str(tmp_path / "not_mounted_here"))
        kf = pull.latest_result(remote, "sq010", "sh020", daemon.client)
        # Keyed for the sidecar's character, on the shot's frames from the sound's.
        assert (kf.character, kf.start_frame, kf.settings["start_frame"]) == ("bob", 7, 7)
        report = pull.pull(scene, kf, PullOptions(namespace="bob"))
        assert report.plan.mapping.complete and os.path.isfile(results[0].keys_path)
    finally:
        daemon.stop()
