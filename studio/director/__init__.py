"""``skyrail director``: the director's web studio on viser, in rooms of one idea each.

:mod:`.app` the shell (the server, the mode switch, the CLI); :mod:`.live` the live mode (the Zenoh feed, the commands
sent, its panel and scene); :mod:`.author` the author mode (a draft opened, edited, saved and flown); :mod:`.drawing`
the scene's nodes both modes draw; :mod:`.page` what the rooms share. Pure, unit-tested: :mod:`.edits` (gizmo moves
into rails, the commands), :mod:`.picture` (a camera's picture in the scene, a click on it), :mod:`.live_scene` (the
live scene's program line and table, over :mod:`studio.live.scene`), :mod:`.drafts` (drafts made of the shot
schema's parts, and their TOML). The CLI's and the tests' names are here.
"""

from __future__ import annotations

from studio.director.app import DEFAULT_PORT, HOME_VIEW, Director, add_arguments, run, serve

__all__ = ["DEFAULT_PORT", "HOME_VIEW", "Director", "add_arguments", "run", "serve"]
