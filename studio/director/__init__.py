"""``skyrail director``: the director's web studio on viser (:mod:`studio.director.app`), on its pure rooms
(:mod:`.edits`, :mod:`.picture`, :mod:`.live_scene`, :mod:`.drafts`). The CLI's and the tests' names are here."""

from __future__ import annotations

from studio.director.app import DEFAULT_PORT, HOME_VIEW, Director, add_arguments, run, serve

__all__ = ["DEFAULT_PORT", "HOME_VIEW", "Director", "add_arguments", "run", "serve"]
