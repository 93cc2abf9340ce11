"""What the rooms of the director's studio share: the viser server, the lock the page's callbacks and the feed take,
the mode shown, the line that tells the last command or edit, notifications, and the view a page opens on; and one
browser page's own GUI and scene (:class:`ClientPage`, where its draft lives)."""

from __future__ import annotations

import logging
import threading
from typing import Any

__all__ = ["HOME_VIEW", "ClientPage", "Page"]

log = logging.getLogger(__name__)

HOME_VIEW = ((-9.0, -11.0, 9.0), (0.0, 0.0, 1.0), 0.9)   # the page's first view: from the south-west, above


class Page:
    """The studio's page: `server` (None until started and once stopped), `lock`, `mode` ("live" or "author")."""

    def __init__(self, mode: str) -> None:
        self.server: Any = None
        self.lock = threading.RLock()
        self.mode = mode
        self.last: Any = None   # the markdown of the last command or edit, once the page is built

    @property
    def open(self) -> bool:
        """Whether the page can be shown anything: the studio is serving."""
        return self.server is not None

    @property
    def gui(self) -> Any:
        """Where the page's panel is added: the server's, seen by every open page."""
        return self.server.gui

    @property
    def scene(self) -> Any:
        """Where the page's scene is drawn: the server's, seen by every open page."""
        return self.server.scene

    def tell(self, text: str) -> None:
        """The last-command line says `text`."""
        if self.last is not None:
            self.last.content = text

    def notify(self, client: Any, title: str, body: str, ok: bool) -> None:
        """A notification to the page of `client` (None: nobody's)."""
        if client is None:
            return
        try:
            client.add_notification(title=title, body=body, auto_close_seconds=6.0, color="green" if ok else "red")
        except Exception as exc:  # noqa: BLE001 - a notification is a courtesy
            log.debug("notification: %s", exc)

    def say(self, client: Any, text: str) -> None:
        """An edit the page could not make: the last line and a notification say why."""
        self.tell(f"**last edit** not done: {text}")
        self.notify(client, "not done", text, ok=False)

    @staticmethod
    def show_home(client: Any) -> None:
        """The overview every page opens on (``HOME_VIEW``: position, look-at point, vertical fov)."""
        position, look_at, fov = HOME_VIEW
        with client.atomic():
            client.camera.fov = fov
            client.camera.up_direction = (0.0, 0.0, 1.0)
            client.camera.position = position
            client.camera.look_at = look_at


class ClientPage(Page):
    """One browser page (a viser client): the studio's server, lock and mode, this page's own GUI and scene (what is
    added there only this page sees), and its own last-edit line (`last`, set once its panel is built). `gone` once
    the page closed: viser has closed its connection by then, and its handles take no more writes."""

    def __init__(self, studio: Page, client: Any) -> None:   # not Page's: the studio's lock and mode are shared
        self.studio, self.client = studio, client
        self.last = None
        self.gone = False

    @property
    def open(self) -> bool:
        return self.studio.open and not self.gone

    def tell(self, text: str) -> None:
        with self.lock:
            if self.open:
                super().tell(text)

    def notify(self, client: Any, title: str, body: str, ok: bool) -> None:
        if self.open:
            super().notify(client, title, body, ok)

    @property  # type: ignore[override]
    def server(self) -> Any:
        return self.studio.server

    @property  # type: ignore[override]
    def lock(self) -> Any:
        return self.studio.lock

    @property  # type: ignore[override]
    def mode(self) -> str:
        return self.studio.mode

    @property
    def gui(self) -> Any:
        return self.client.gui

    @property
    def scene(self) -> Any:
        return self.client.scene
