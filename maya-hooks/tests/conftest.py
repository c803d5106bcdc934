"""Shared helpers: fixture folders, WAVs, the Rust binary, a stand-in daemon on loopback."""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import threading
import wave
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any, Callable

import pytest

HOOKS = Path(__file__).resolve().parents[1]
REPO = HOOKS.parent
FIXTURES = HOOKS / "tests" / "fixtures"


def write_wav(path: Path, seconds: float, rate: int = 16000, tone: float = 220.0) -> Path:
    """A mono 16-bit WAV: a tone whose loudness comes and goes like syllables."""
    n = round(seconds * rate)
    frames = bytearray()
    for i in range(n):
        t = i / rate
        envelope = max(0.0, math.sin(2 * math.pi * 2.5 * t)) ** 2
        s = int(12000 * envelope * math.sin(2 * math.pi * tone * t))
        frames += s.to_bytes(2, "little", signed=True)
    with wave.open(str(path), "wb") as w:
        w.setnchannels(1)
        w.setsampwidth(2)
        w.setframerate(rate)
        w.writeframes(bytes(frames))
    return path


_binary: Path | None = None


def audio2rig_binary() -> Path:
    """target/debug/audio2rig (under CARGO_TARGET_DIR if set), built or brought up to date with
    cargo when cargo is here; the tests that need it are skipped, saying why, only when there is
    neither cargo nor a binary."""
    global _binary
    if _binary is not None:
        return _binary
    exe = Path(os.environ.get("CARGO_TARGET_DIR") or REPO / "target") / "debug" / "audio2rig"
    cargo = shutil.which("cargo")
    if cargo:
        done = subprocess.run(
            [cargo, "build", "--quiet", "-p", "audio2rig", "--bin", "audio2rig"],
            cwd=REPO,
            capture_output=True,
            text=True,
        )
        if done.returncode != 0:
            pytest.fail(f"cargo build -p audio2rig failed:\n{done.stderr[-4000:]}")
    if not exe.exists():
        pytest.skip(f"needs the Rust binary {exe}: no cargo on PATH to build it")
    _binary = exe
    return exe


def run_audio2rig(*args: str | os.PathLike[str]) -> subprocess.CompletedProcess[str]:
    done = subprocess.run(
        [str(audio2rig_binary()), *map(str, args)], capture_output=True, text=True, cwd=REPO
    )
    if done.returncode != 0:
        raise AssertionError(
            f"audio2rig {' '.join(map(str, args))} failed ({done.returncode}):\n"
            f"{done.stdout}\n{done.stderr}"
        )
    return done


class FakeDaemon:
    """Answers like the daemon's API on 127.0.0.1: `respond(request_json)` for `POST /preview`
    and `respond_get(path)` for GETs return (status, body); `requests` keeps what was asked."""

    def __init__(self) -> None:
        self.requests: list[dict[str, Any]] = []
        self.respond: Callable[[dict[str, Any]], tuple[int, bytes]] = lambda _req: (
            500,
            b'{"error": "no answer configured"}',
        )
        self.respond_get: Callable[[str], tuple[int, bytes]] = lambda _path: (
            404,
            b'{"error": "no such endpoint"}',
        )
        daemon = self

        class Handler(BaseHTTPRequestHandler):
            def do_POST(self) -> None:
                length = int(self.headers.get("Content-Length", "0"))
                body = json.loads(self.rfile.read(length) or b"{}")
                body["_path"] = self.path
                body["_content_type"] = self.headers.get("Content-Type")
                daemon.requests.append(body)
                if self.path != "/preview":
                    status, data = 404, b'{"error": "no such endpoint"}'
                else:
                    status, data = daemon.respond(body)
                self.send_response(status)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(data)))
                self.end_headers()
                self.wfile.write(data)

            def do_GET(self) -> None:
                daemon.requests.append({"_path": self.path, "_method": "GET"})
                status, data = daemon.respond_get(self.path)
                self.send_response(status)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(data)))
                self.end_headers()
                self.wfile.write(data)

            def log_message(self, *_args: Any) -> None:
                pass

        self.server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self.server.server_address[1]}"
        self.thread = threading.Thread(target=self.server.serve_forever, daemon=True)
        self.thread.start()

    def close(self) -> None:
        self.server.shutdown()
        self.server.server_close()


@pytest.fixture
def daemon() -> Any:
    d = FakeDaemon()
    yield d
    d.close()
