"""``skyrail view``: a live Foxglove WebSocket server fed from Zenoh, to watch a shot in 3D while it flies.

Open ``ws://127.0.0.1:8765`` in Foxglove (app.foxglove.dev or the desktop app, "Foxglove
WebSocket" data source) and add a 3D panel. The server (the Foxglove SDK's) publishes the
scene of :mod:`studio.recording.foxglove_scene` (``/scene/*``, ``/tf``, ``/drones/<drone>/pose``) and a
JSON copy of every skyrail message on ``/`` + its key, built from Zenoh subscriptions on
``skyrail/**`` as they arrive. It works the same on a live shot and on ``skyrail replay``.
Binds 127.0.0.1 unless ``--host`` says otherwise.
"""

from __future__ import annotations

import argparse
import logging
import queue
import threading
import time
from collections.abc import Callable
from typing import Any

import foxglove
from foxglove import Context

from protocol.cliargs import port
from protocol.keys import ROOT
from protocol.zenoh_glue import ZenohConfig, ZenohSession, add_zenoh_arguments, feed_queue, open_session, undeclare_all
from studio.recording.foxglove_scene import SceneInfo
from studio.recording.foxglove_sink import FoxgloveSink
from studio.recording.record import resolve_shot_arg, run_server_tool

__all__ = ["DEFAULT_PORT", "LiveView", "add_arguments", "run", "serve"]

log = logging.getLogger(__name__)

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8765
EVERYTHING = f"{ROOT}/**"


class LiveView:
    """The WebSocket server and its Zenoh feed; ``start()`` then ``stop()`` (or ``with``).

    Zenoh callbacks only queue the samples; one worker thread turns them into Foxglove messages,
    so a slow client never stalls Zenoh (the SDK drops the oldest data for a client that lags).
    """

    def __init__(self, session: ZenohSession, *, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT,
                 shot: Any = None, key_expr: str = EVERYTHING, name: str = "skyrail") -> None:
        self.session = session
        self.host = host
        self.requested_port = port
        self.key_expr = key_expr
        self.name = name
        self.info = SceneInfo.from_shot(shot)
        self.context: Context | None = None
        self.server: Any = None
        self.sink: FoxgloveSink | None = None
        self._inbox: queue.SimpleQueue[tuple[str, str, Any, int] | None] = queue.SimpleQueue()
        self._declared: list[Any] = []
        self._worker: threading.Thread | None = None
        self.received = 0

    @property
    def port(self) -> int:
        """The port the server listens on (the real one when started with port 0)."""
        return int(self.server.port) if self.server is not None else self.requested_port

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def start(self) -> LiveView:
        """Start the server (raises RuntimeError with one line if it cannot listen), then subscribe."""
        self.context = Context()
        try:
            self.server = foxglove.start_server(name=self.name, host=self.host, port=self.requested_port,
                                                context=self.context)
        except Exception as exc:  # noqa: BLE001 - the SDK's error type is not part of its API
            raise RuntimeError(f"cannot serve on {self.host}:{self.requested_port}: {exc}") from None
        self.sink = FoxgloveSink(self.context, self.info, raw=False, json_mirror=True, scene=True)
        self.sink.tick(time.time_ns())  # rails and obstacles at once
        self._worker = threading.Thread(target=self._drain, name="skyrail-view", daemon=True)
        self._worker.start()
        inbox = self._inbox

        self._declared.extend(feed_queue(self.session, self.key_expr, inbox, "view"))
        return self

    def _drain(self) -> None:
        assert self.sink is not None
        while True:
            try:
                item = self._inbox.get(timeout=0.2)
            except queue.Empty:
                self.sink.tick(time.time_ns())
                continue
            if item is None:
                return
            what, key, value, t_ns = item
            try:
                if what == "put":
                    self.sink.put(key, value, t_ns)
                    self.received += 1
                else:
                    self.sink.liveliness(key, value, t_ns)
            except Exception:  # noqa: BLE001 - one bad sample must not stop the view
                log.exception("view: could not show a sample on %s", key)

    def stop(self) -> None:
        """Undeclare the subscriptions, finish the worker, stop the server; idempotent."""
        undeclare_all(self._declared)
        if self._worker is not None:
            self._inbox.put(None)
            self._worker.join(5.0)
            self._worker = None
        if self.sink is not None:
            self.sink.close()
            self.sink = None
        if self.server is not None:
            self.server.stop()
            self.server = None

    def __enter__(self) -> LiveView:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


def serve(session_or_args: ZenohSession | argparse.Namespace | ZenohConfig, *, host: str = DEFAULT_HOST,
          port: int = DEFAULT_PORT, shot: Any = None, stop_event: threading.Event | None = None,
          on_ready: Callable[[LiveView], None] | None = None) -> None:
    """Serve the live view until `stop_event` is set (blocking; run it in a thread from asyncio)."""
    own = not isinstance(session_or_args, ZenohSession)
    session = open_session(session_or_args) if own else session_or_args
    stop_event = stop_event if stop_event is not None else threading.Event()
    try:
        with LiveView(session, host=host, port=port, shot=shot) as view:
            if on_ready is not None:
                on_ready(view)
            while not stop_event.wait(0.2):
                pass
    finally:
        if own:
            session.close()


def add_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """``skyrail view [--host H] [--port P] [--shot SHOT]`` and the Zenoh flags."""
    parser.add_argument("--host", default=DEFAULT_HOST, help=f"address to bind (default {DEFAULT_HOST}: this machine only)")
    parser.add_argument("--port", type=port, default=DEFAULT_PORT, help=f"WebSocket port (default {DEFAULT_PORT})")
    parser.add_argument("--shot", default=None, help="shot file or shipped shot name: draws its rails and obstacles, "
                                                     "actor sizes and camera frusta")
    add_zenoh_arguments(parser, identity="observer")
    return parser


def run(args: argparse.Namespace, *, stop: threading.Event | None = None) -> int:
    """The CLI: serve until ctrl-C/SIGTERM; 0 on a clean stop, 2 on bad input, 1 if it cannot listen or reach Zenoh."""
    shot = resolve_shot_arg(args.shot)
    return run_server_tool("view", args, stop,
                           lambda session, stop, on_ready: serve(session, host=args.host, port=args.port, shot=shot,
                                                                 stop_event=stop, on_ready=on_ready),
                           lambda v: f"Foxglove WebSocket server on {v.url} (open it in Foxglove: "
                                     f"https://app.foxglove.dev/?ds=foxglove-websocket&ds.url={v.url}); ctrl-C to stop")
