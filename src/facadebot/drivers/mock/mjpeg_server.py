"""A camera that serves MJPEG over HTTP on loopback: the frames you hand it, as IP cameras do.

``GET <path>`` answers ``multipart/x-mixed-replace; boundary=frame``; each part is one JPEG
with its ``Content-Type`` and ``Content-Length`` (what FFMPEG's mpjpeg demuxer, and so
``cv2.VideoCapture(url, cv2.CAP_FFMPEG)``, and browsers read). A client gets the newest frame
as soon as it connects, then every new one; a client slower than the frames skips to the
newest (no backlog is kept per client, as a live camera keeps none). :meth:`MjpegServer.stop`
closes every connection at once, as the kernel does for a killed server; :meth:`start` again
listens on the same port (address reuse), so a test can take the camera away and bring it back.
Other paths answer 404.

::

    with MjpegServer() as server:        # 127.0.0.1, a free port
        server.push(frame_bgr)           # from any thread: encoded once, sent to every client
        driver = CameraDriver(server.url)

FFMPEG probes a few frames while it opens a stream, so keep pushing while a client connects.

Run as a program it serves a moving test pattern until it is stopped, and prints its URL on
stdout once it listens (the readiness handshake for whoever started it)::

    python -m facadebot.drivers.mock.mjpeg_server --port 8090 --rate-hz 10 --size 640x480
"""

from __future__ import annotations

import argparse
import contextlib
import signal
import socket
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from types import TracebackType
from typing import Any, Self
from urllib.parse import urlsplit

import numpy as np

BOUNDARY = "frame"


class _Server(ThreadingHTTPServer):
    daemon_threads = True
    allow_reuse_address = True
    owner: MjpegServer


class _Handler(BaseHTTPRequestHandler):
    server: _Server
    server_version = "facadebot-mock-mjpeg/1"

    def do_GET(self) -> None:
        owner = self.server.owner
        if urlsplit(self.path).path != owner.path:
            self.send_error(404, f"the stream is at {owner.path}")
            return
        self.send_response(200)
        self.send_header("Content-Type", f"multipart/x-mixed-replace; boundary={BOUNDARY}")
        self.send_header("Cache-Control", "no-cache, no-store")
        self.send_header("Connection", "close")
        self.end_headers()
        owner._serve_client(self.connection, self.wfile)

    def log_message(self, format: str, *args: Any) -> None:
        return None  # one line per request on stderr would be noise in tests and the simulator


class MjpegServer:
    """MJPEG over HTTP on ``host:port`` (port 0: a free one); see the module docstring."""

    def __init__(
        self,
        *,
        host: str = "127.0.0.1",
        port: int = 0,
        path: str = "/stream.mjpg",
        jpeg_quality: int = 90,
    ) -> None:
        self.host = host
        self.path = path
        self.jpeg_quality = jpeg_quality
        self._port = port
        self._cond = threading.Condition()
        self._jpeg: bytes | None = None
        self._seq = 0
        self._stopping = False
        self._clients: set[socket.socket] = set()
        self._server: _Server | None = None
        self._thread: threading.Thread | None = None
        self.frames_pushed = 0
        self.parts_sent = 0
        """Frames written to clients, all clients together."""
        self.connections = 0
        """Stream requests served so far (a reconnecting client counts again)."""

    # ----------------------------------------------------------------------- life cycle

    def start(self) -> Self:
        """Listen (on the port of the last start, if there was one) and serve in a thread."""
        if self._server is not None:
            raise RuntimeError(f"{self.url}: already serving")
        server = _Server((self.host, self._port), _Handler)
        server.owner = self
        self._port = server.server_address[1]
        self._stopping = False
        self._server = server
        self._thread = threading.Thread(
            target=server.serve_forever,
            kwargs={"poll_interval": 0.05},
            name=f"mjpeg server :{self._port}",
            daemon=True,
        )
        self._thread.start()
        return self

    def stop(self) -> None:
        """Close every client connection at once and stop listening (idempotent)."""
        server, self._server = self._server, None
        if server is None:
            return
        with self._cond:
            self._stopping = True
            clients = list(self._clients)
            self._cond.notify_all()
        for sock in clients:
            with contextlib.suppress(OSError):  # the client may have gone already
                sock.shutdown(socket.SHUT_RDWR)
        server.shutdown()
        server.server_close()
        if self._thread is not None:
            self._thread.join()

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(
        self, kind: type[BaseException] | None, err: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.stop()

    @property
    def port(self) -> int:
        return self._port

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self._port}{self.path}"

    @property
    def clients(self) -> int:
        """Clients connected now."""
        with self._cond:
            return len(self._clients)

    def wait_for_clients(self, n: int = 1, timeout_s: float = 10.0) -> bool:
        """Block until at least ``n`` clients are connected; False after ``timeout_s``."""
        with self._cond:
            return self._cond.wait_for(lambda: len(self._clients) >= n, timeout_s)

    # ----------------------------------------------------------------------- frames

    def push(self, frame_bgr: np.ndarray) -> None:
        """Encode a BGR (or grey) image as JPEG and make it the frame every client gets next."""
        import cv2

        ok, jpeg = cv2.imencode(".jpg", frame_bgr, [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
        if not ok:
            raise ValueError(f"cannot encode a {frame_bgr.shape} {frame_bgr.dtype} image as JPEG")
        self.push_jpeg(jpeg.tobytes())

    def push_jpeg(self, jpeg: bytes) -> None:
        """The same with a JPEG already encoded."""
        with self._cond:
            self._jpeg = jpeg
            self._seq += 1
            self.frames_pushed += 1
            self._cond.notify_all()

    def _serve_client(self, sock: socket.socket, out: Any) -> None:
        with self._cond:
            self._clients.add(sock)
            self.connections += 1
            self._cond.notify_all()
        sent = 0

        def ready() -> bool:
            return self._stopping or self._seq > sent

        try:
            while True:
                with self._cond:
                    self._cond.wait_for(ready)
                    if self._stopping:
                        return
                    sent, jpeg = self._seq, self._jpeg
                assert jpeg is not None
                out.write(
                    f"--{BOUNDARY}\r\nContent-Type: image/jpeg\r\n"
                    f"Content-Length: {len(jpeg)}\r\n\r\n".encode()
                    + jpeg
                    + b"\r\n"
                )
                with self._cond:
                    self.parts_sent += 1
        except OSError:  # the client went away (or stop() shut its socket): that ends it
            return
        finally:
            with self._cond:
                self._clients.discard(sock)


def pattern_frame(index: int, width: int = 640, height: int = 480) -> np.ndarray:
    """Frame ``index`` of a moving test pattern: colour bars that scroll, a bar that sweeps."""
    x = np.arange(width)
    bars = np.array(
        [[255, 255, 255], [0, 255, 255], [255, 255, 0], [0, 255, 0], [255, 0, 255], [0, 0, 255]],
        np.uint8,
    )
    row = bars[((x + 4 * index) * len(bars) // width) % len(bars)]
    image = np.repeat(row[None, :, :], height, axis=0)
    sweep = (8 * index) % width
    image[:, sweep : sweep + 8] = 0
    return image


def main(argv: list[str] | None = None) -> None:
    """Serve :func:`pattern_frame` at ``--rate-hz`` until SIGTERM or SIGINT."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--host", default="127.0.0.1")
    parser.add_argument("--port", type=int, default=0, help="0: a free port")
    parser.add_argument("--path", default="/stream.mjpg")
    parser.add_argument("--rate-hz", type=float, default=10.0)
    parser.add_argument("--size", default="640x480", help="WIDTHxHEIGHT")
    args = parser.parse_args(argv)
    width, height = (int(v) for v in args.size.lower().split("x"))
    done = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: done.set())
    with MjpegServer(host=args.host, port=args.port, path=args.path) as server:
        server.push(pattern_frame(0, width, height))
        print(server.url, flush=True)
        index = 1
        while not done.wait(1.0 / args.rate_hz):
            server.push(pattern_frame(index, width, height))
            index += 1


if __name__ == "__main__":
    main()
