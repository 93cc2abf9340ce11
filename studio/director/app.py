"""``skyrail director``: the director's web studio on viser: watch and steer a shot live, or author one and fly it.

Open the printed URL in a browser. **Live** (:mod:`studio.director.live`): a shot flying, fed from Zenoh, its
drones, cameras, rails and actors in the scene; drag a rail's points, click on a camera's picture to frame, take a
camera into the cut, land. **Author** (:mod:`studio.director.author`): open or draft a shot, drag its points, save it
as TOML and fly it in the in-process simulator. The live mode is one for every open page (one shot flies); the mode
shown is too; each page has a draft of its own (its author panel and scene are that page's viser client's). This is
the shell: the server, the page's top (the mode, the last command), a page's author mode made as it connects and
dropped as it goes, the mode switch that draws the scene (:mod:`studio.director.drawing`) again, and the CLI.
"""

from __future__ import annotations

import argparse
import threading
from pathlib import Path
from typing import Any

from protocol.cliargs import port
from protocol.shot import Camera, Shot
from protocol.zenoh_glue import ZenohSession, add_zenoh_arguments
from studio.director.author import AuthorMode
from studio.director.drawing import Drawing
from studio.director.live import LiveMode
from studio.director.page import HOME_VIEW, ClientPage, Page
from studio.recording.record import resolve_shot_arg, run_server_tool
from vehicle.camera import intrinsics_of

__all__ = ["DEFAULT_PORT", "HOME_VIEW", "Director", "add_arguments", "run", "serve"]

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8080
PAGES_NOTE = ("**each page edits its own draft** (its own Save and Fly it; a reloaded page starts again from the "
              "shot); the mode is every page's")
HOW_TO_GO_LIVE = ("start a shot with its studio (skyrail demo SHOT --realtime --director), or connect to a running "
                  "one's router with --connect ENDPOINT (the demo prints it); author a shot on its own with --author")


class Director:
    """The viser server, its page in two modes and its Zenoh feed; ``start()`` then ``stop()``.

    `authors` holds each open page's author mode by its viser client id; page k (counted from 1 as pages connect)
    saves to and flies into ``out_dir/page-k``."""

    def __init__(self, session: ZenohSession | None, shot: Shot | None, *, host: str = DEFAULT_HOST,
                 port: int = DEFAULT_PORT, out_dir: Path = Path("skyrail-director"), mode: str | None = None) -> None:
        self.host, self.requested_port = host, port
        self.page = Page(mode or "live")
        self.drawing = Drawing(self.page)
        intrinsics = intrinsics_of(shot.camera if shot is not None else Camera())
        self.live = LiveMode(self.page, self.drawing, session, shot, intrinsics)
        self.shot, self.out_dir = shot, Path(out_dir)
        self.authors: dict[int, AuthorMode] = {}
        self._pages_opened = 0
        self._mode: Any = None   # the mode's dropdown
        self._folders: dict[str, Any] = {}

    # ------------------------------------------------------------------ lifecycle
    @property
    def port(self) -> int:
        server = self.page.server
        return int(server.get_port()) if server is not None else self.requested_port

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}"

    def start(self) -> Director:
        import viser  # start-up time: every skyrail command imports this package to build its parser

        try:
            server = viser.ViserServer(host=self.host, port=self.requested_port, label="skyrail director", verbose=False)
        except OSError as exc:
            raise RuntimeError(f"cannot serve on {self.host}:{self.requested_port}: {exc}") from None
        self.page.server = server
        server.scene.set_up_direction("+z")
        # no image-based lighting and no shadows: both cost a browser without a GPU seconds of work per page
        server.scene.configure_environment_map(None)
        server.scene.configure_default_lights(True, cast_shadow=False)
        server.scene.add_grid("/grid", width=30.0, height=30.0, cell_size=1.0, section_size=5.0)
        self._build_gui()
        self.draw()
        server.on_client_connect(self._connected)    # after the panel: a page's author mode goes in its folder
        server.on_client_disconnect(self._disconnected)
        self.live.start()
        return self

    def stop(self) -> None:
        self.live.stop()
        with self.page.lock:   # a page's callback under way (a save redrawing the scene) ends first
            for author in self.authors.values():
                author.close()
            self.authors.clear()
            if self.page.server is not None:
                self.page.server.stop()
                self.page.server = None

    def __enter__(self) -> Director:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ------------------------------------------------------------------ the page
    def _build_gui(self) -> None:
        gui = self.page.server.gui
        gui.configure_theme(titlebar_content=None, control_width="large")
        gui.add_markdown("## skyrail director")
        mode = self._mode = gui.add_dropdown("Mode", ("live", "author"), initial_value=self.page.mode)

        @mode.on_update
        def _(_e: Any) -> None:
            self.set_mode(mode.value)

        self.page.last = gui.add_markdown("**last command** -")
        self._folders = {"live": gui.add_folder("Live"), "author": gui.add_folder("Author", visible=False)}
        self.live.build_gui(self._folders["live"])
        with self._folders["author"]:
            gui.add_markdown(PAGES_NOTE)
        self.set_mode(self.page.mode)

    # ------------------------------------------------------------------ a page's own draft
    def _connected(self, client: Any) -> None:
        """A page opened: its home view, and its author mode (a draft of its own) in the author folder."""
        self.page.show_home(client)
        with self.page.lock:
            if self.page.server is None:   # stopped meanwhile
                return
            self._pages_opened += 1
            page = ClientPage(self.page, client)
            author = AuthorMode(page, Drawing(page), self.shot, self.out_dir / f"page-{self._pages_opened}",
                                redraw=lambda: self._draw_author(author))
            author.build_gui(self._folders["author"])
            self.authors[client.client_id] = author
            self._draw_author(author)

    def _disconnected(self, client: Any) -> None:
        self.live.follow.pop(client.client_id, None)
        with self.page.lock:
            author = self.authors.pop(client.client_id, None)
            if author is not None:
                author.page.gone = True   # a callback of the page still under way shows nothing more
                author.close(page_gone=True)   # its preview's player stopped; its nodes and widgets went with it

    def _draw_author(self, author: AuthorMode) -> None:
        """One page's draft drawn again on its own scene (nothing of it in the live mode)."""
        with self.page.lock:
            if not author.page.open:
                return
            author.drawing.clear()
            if self.page.mode == "author":
                author.draw()

    def set_mode(self, mode: str) -> None:
        self.page.mode = mode
        for name, folder in self._folders.items():
            folder.visible = name == mode
        self.live.follow.clear()
        if self._mode is not None and self._mode.value != mode:
            self._mode.value = mode
        self.draw()

    def draw(self) -> None:
        """The scene drawn again for the mode shown."""
        with self.page.lock:
            if self.page.server is None:   # stopped meanwhile
                return
            self.drawing.clear()
            for author in self.authors.values():
                self._draw_author(author)
            if self.page.mode != "author":
                self.live.draw()


def serve(session: ZenohSession | None, shot: Shot | None, *, host: str, port: int, out_dir: Path,
          stop_event: threading.Event, on_ready=None, mode: str | None = None) -> None:
    """Serve the studio until `stop_event` is set (blocking)."""
    with Director(session, shot, host=host, port=port, out_dir=out_dir, mode=mode) as director:
        if on_ready is not None:
            on_ready(director)
        while not stop_event.wait(0.2):
            pass


def add_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """``skyrail director [SHOT] [--host H] [--port P] [--out DIR] [--author]`` and the Zenoh flags.

    With ``--secure DIR`` the studio presents the operator's certificate (``--identity`` names another);
    a secured router takes commands only on the shot's own keys, so name the SHOT there.
    """
    parser.add_argument("shot", nargs="?", default=None,
                        help="shot file or shipped shot name: the shot flying (its rails, actors, cameras) and the draft")
    parser.add_argument("--host", default=DEFAULT_HOST, help=f"address to bind (default {DEFAULT_HOST}: this machine only)")
    parser.add_argument("--port", type=port, default=DEFAULT_PORT, help=f"HTTP port (default {DEFAULT_PORT})")
    parser.add_argument("--out", default="skyrail-director", help="where saved shots and flown reports go by default")
    parser.add_argument("--author", action="store_true", help="open in the author mode (default: live)")
    add_zenoh_arguments(parser, identity="operator")   # in a secured studio the director is the operator
    return parser


def zenoh_asked(args: argparse.Namespace) -> bool:
    """Whether any Zenoh flag was given (an author mode with none needs no router)."""
    return any(getattr(args, k, None) is not None for k in ("mode", "connect", "listen", "config", "secure"))


def run(args: argparse.Namespace, *, stop: threading.Event | None = None) -> int:
    """The CLI: serve until ctrl-C/SIGTERM; 0 on a clean stop, 2 on bad input, 1 if it cannot listen or reach Zenoh.

    ``--author`` with no Zenoh flag opens no session: a shot is authored (and flown, in-process) with no router."""
    shot = resolve_shot_arg(args.shot)
    offline = args.author and not zenoh_asked(args)

    def ready(d: Director) -> str:
        alone = " (author mode on its own: no Zenoh session; --connect ENDPOINT to watch a live shot too)" if offline else ""
        return f"studio on {d.url} (open it in a browser){alone}; ctrl-C to stop"

    return run_server_tool("director", args, stop,
                           lambda session, stop, on_ready: serve(session, shot, host=args.host, port=args.port,
                                                                 out_dir=Path(args.out), stop_event=stop, on_ready=on_ready,
                                                                 mode="author" if args.author else None),
                           ready, offline=offline, hint=HOW_TO_GO_LIVE)
