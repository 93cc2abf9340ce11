"""Every Zenoh key expression skyrail uses, built and parsed in one place.

All keys of a shot live under ``skyrail/<shot>/`` where ``<shot>`` is ``slug(shot.name)``:

==============================  =============  ===========================================
key                             how            what
==============================  =============  ===========================================
``agents/<drone>``              liveliness     the agent of `drone` is alive (its token)
``plan/<drone>``                pub/sub        ``PlanMsg``: the drone's newest horizon plan
``state/<drone>``               pub/sub        ``DroneStateMsg``
``stats/<drone>``               pub/sub        ``SolveStatsMsg``
``token``                       pub/sub        ``TokenMsg``: who may plan now
``token_done/<holder>``         pub/sub        ``TokenDoneMsg``: the holder hands it back (the scene: ready)
``tick``                        pub/sub        ``TickMsg``: the coordinator's clock
``mocap/<name>``                pub/sub        ``MocapMsg``: a subject's measurement
``cmd/<drone>/<verb>``          query/reply    ``FramingCmd`` / ``RailCmd`` / ``LandCmd``
==============================  =============  ===========================================

Operator commands (`verb` one of ``framing``, ``rail``, ``land``) are Zenoh *queries*, not
puts: the agent of `drone` serves ``cmd/<drone>/*`` with a queryable and replies with a
``CmdReply`` on the concrete key, so ``skyrail set`` learns whether the command was applied
(and a query with no agent behind it returns no reply at once, rather than vanishing).

Names (drones, subjects) become key chunks, so :func:`check_name` refuses what Zenoh would
read as structure or wildcards: ``/ * $ ? #``, whitespace, control characters, a leading
``@`` (a verbatim chunk that wildcards never match), and the empty name.
"""

from __future__ import annotations

import re
import unicodedata
from dataclasses import dataclass
from typing import Any, NamedTuple

__all__ = [
    "COMMAND_VERBS",
    "FAMILIES",
    "KeyInfo",
    "ROOT",
    "ShotKeys",
    "check_name",
    "name_of",
    "parse",
    "slug",
]

ROOT = "skyrail"
COMMAND_VERBS = ("framing", "rail", "land")
NAMED_FAMILIES = ("agents", "plan", "state", "stats", "mocap", "token_done")
SINGLE_FAMILIES = ("token", "tick")
FAMILIES = NAMED_FAMILIES + SINGLE_FAMILIES + ("cmd",)

_SLUG = re.compile(r"^[a-z0-9](?:[a-z0-9-]*[a-z0-9])?$")
_MAX_SLUG = 64
_FORBIDDEN = {"/": "'/'", "*": "'*'", "$": "'$'", "?": "'?'", "#": "'#'"}


def check_name(name: Any, what: str = "name") -> str:
    """`name` itself if it can be a key chunk; otherwise ValueError saying what is wrong with it."""
    if not isinstance(name, str):
        raise ValueError(f"{what} must be a string, got {type(name).__name__}")
    if not name:
        raise ValueError(f"{what} must not be empty")
    for ch in name:
        if ch in _FORBIDDEN:
            raise ValueError(f"{what} {name!r} cannot be used in a Zenoh key: it contains {_FORBIDDEN[ch]}")
        if ch.isspace():
            raise ValueError(f"{what} {name!r} cannot be used in a Zenoh key: it contains whitespace")
        if unicodedata.category(ch) in ("Cc", "Cf", "Cs", "Co", "Cn"):
            raise ValueError(f"{what} {name!r} cannot be used in a Zenoh key: it contains the control character {ch!r}")
    if name.startswith("@"):
        raise ValueError(f"{what} {name!r} cannot be used in a Zenoh key: it starts with '@' (a verbatim chunk)")
    return name


def slug(shot_name: str) -> str:
    """A key chunk for a shot name: ASCII lower case, digits and single dashes ("two actors, two cameras" -> "two-actors-two-cameras").

    Accents are dropped ("Nägeli" -> "nageli"), every other run of characters becomes one dash,
    the result is cut to 64 characters. A name with no letter or digit at all gives "unnamed".
    """
    ascii_name = unicodedata.normalize("NFKD", str(shot_name)).encode("ascii", "ignore").decode("ascii")
    s = re.sub(r"[^a-z0-9]+", "-", ascii_name.lower()).strip("-")
    s = s[:_MAX_SLUG].rstrip("-")
    return s or "unnamed"


class KeyInfo(NamedTuple):
    """A parsed skyrail key: its shot slug, family (``"plan"``, ``"cmd"``, ...), name and command verb."""

    shot: str
    family: str
    name: str | None = None
    verb: str | None = None


@dataclass(frozen=True)
class ShotKeys:
    """The keys of one shot. ``ShotKeys.for_shot(shot)`` from a Shot or its name; ``ShotKeys.any()`` for every shot.

    Methods taking a name give concrete keys; the ``all_*`` properties give the wildcard keys
    to subscribe to. In ``ShotKeys.any()`` every key has ``*`` for the shot: use it to
    subscribe, not to publish.
    """

    shot: str

    def __post_init__(self) -> None:
        if self.shot != "*" and not (_SLUG.match(self.shot) and len(self.shot) <= _MAX_SLUG):
            raise ValueError(f"shot key chunk {self.shot!r} is not a slug ([a-z0-9-], see keys.slug)")

    @classmethod
    def for_shot(cls, shot: Any) -> ShotKeys:
        """Keys for a ``protocol.shot.Shot`` (or anything with a ``name``) or a shot name string."""
        name = shot if isinstance(shot, str) else shot.name
        return cls(slug(name))

    @classmethod
    def any(cls) -> ShotKeys:
        return cls("*")

    @property
    def prefix(self) -> str:
        return f"{ROOT}/{self.shot}"

    @property
    def everything(self) -> str:
        """Every key of the shot (``skyrail/<shot>/**``)."""
        return f"{self.prefix}/**"

    def _named(self, family: str, name: str, what: str) -> str:
        return f"{self.prefix}/{family}/{check_name(name, what)}"

    # concrete keys
    def agent(self, drone: str) -> str:
        """Liveliness token of `drone`'s agent."""
        return self._named("agents", drone, "drone name")

    def plan(self, drone: str) -> str:
        return self._named("plan", drone, "drone name")

    def state(self, drone: str) -> str:
        return self._named("state", drone, "drone name")

    def stats(self, drone: str) -> str:
        return self._named("stats", drone, "drone name")

    def mocap(self, name: str) -> str:
        return self._named("mocap", name, "subject name")

    def cmd(self, drone: str, verb: str) -> str:
        """The query key of one operator command (`verb`: framing, rail or land)."""
        if verb not in COMMAND_VERBS:
            raise ValueError(f"command {verb!r} is not one of {', '.join(COMMAND_VERBS)}")
        return f"{self._named('cmd', drone, 'drone name')}/{verb}"

    def cmds(self, drone: str) -> str:
        """Every command key of `drone` (the agent's queryable)."""
        return f"{self._named('cmd', drone, 'drone name')}/*"

    @property
    def token(self) -> str:
        return f"{self.prefix}/token"

    def token_done(self, holder: str) -> str:
        """Where `holder` (a drone, or the scene saying it is ready) hands the token back: a key of its own, so that
        a secured router lets each identity send only its own hand-back."""
        return self._named("token_done", holder, "holder name")

    @property
    def all_token_done(self) -> str:
        """Every holder's hand-back (the coordinator's subscription)."""
        return f"{self.prefix}/token_done/*"

    @property
    def tick(self) -> str:
        return f"{self.prefix}/tick"

    @property
    def token_traffic(self) -> str:
        """``token`` and every ``token_done/<holder>`` in one subscription (so their order is kept): ``TokenTraffic``."""
        return f"{self.prefix}/token$*/**"

    # wildcards
    @property
    def all_agents(self) -> str:
        return f"{self.prefix}/agents/*"

    @property
    def all_plans(self) -> str:
        return f"{self.prefix}/plan/*"

    @property
    def all_states(self) -> str:
        return f"{self.prefix}/state/*"

    @property
    def all_stats(self) -> str:
        return f"{self.prefix}/stats/*"

    @property
    def all_mocap(self) -> str:
        return f"{self.prefix}/mocap/*"

    @property
    def all_cmds(self) -> str:
        return f"{self.prefix}/cmd/*/*"


def parse(key: Any) -> KeyInfo:
    """The parts of a concrete skyrail key (a str or a Zenoh KeyExpr); ValueError if it is not one."""
    text = str(key)
    parts = text.split("/")
    if len(parts) < 3 or parts[0] != ROOT:
        raise ValueError(f"{text!r} is not a skyrail key (expected {ROOT}/<shot>/...)")
    shot, family, rest = parts[1], parts[2], parts[3:]
    if not _SLUG.match(shot):
        raise ValueError(f"{text!r}: shot chunk {shot!r} is not a slug")
    if family in SINGLE_FAMILIES and not rest:
        return KeyInfo(shot, family)
    if family in NAMED_FAMILIES and len(rest) == 1:
        try:
            return KeyInfo(shot, family, check_name(rest[0]))
        except ValueError as exc:
            raise ValueError(f"{text!r}: {exc}") from None
    if family == "cmd" and len(rest) == 2:
        try:
            name = check_name(rest[0])
        except ValueError as exc:
            raise ValueError(f"{text!r}: {exc}") from None
        if rest[1] not in COMMAND_VERBS:
            raise ValueError(f"{text!r}: command {rest[1]!r} is not one of {', '.join(COMMAND_VERBS)}")
        return KeyInfo(shot, family, name, rest[1])
    raise ValueError(f"{text!r} is not a skyrail key of a known form ({ROOT}/<shot>/<family>[/<name>[/<verb>]])")


def name_of(key: Any, family: str) -> str:
    """The drone or subject name in a key of `family` (e.g. the drone of a plan key); ValueError otherwise."""
    info = parse(key)
    if info.family != family or info.name is None:
        raise ValueError(f"{str(key)!r} is not a {family}/<name> key")
    return info.name
