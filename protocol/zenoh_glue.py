"""The Zenoh glue, one import for the roles: every name of :mod:`protocol.zenoh_config` (sessions from the
common flags, mutual TLS), :mod:`protocol.zenoh_bridge` (the asyncio bridge, blocking queries) and
:mod:`protocol.zenoh_threads` (tools with worker threads of their own). Only ``protocol`` imports zenoh."""

from __future__ import annotations

from protocol.zenoh_bridge import AsyncBridge, LivelinessEvent, QueryReply, Received, Request, Stamped, open_bridge, request
from protocol.zenoh_config import (
    DEFAULT_ENDPOINT,
    MODES,
    SECURE_ENDPOINT,
    LivelinessToken,
    Publisher,
    SessionError,
    ZenohConfig,
    ZenohSession,
    add_zenoh_arguments,
    config_from_flags,
    describe,
    listen_endpoints,
    open_session,
    zenoh_config,
)
from protocol.zenoh_threads import BoundedInbox, blocking_publisher, feed_queue, undeclare_all

__all__ = [
    "AsyncBridge",
    "LivelinessToken",
    "Publisher",
    "ZenohConfig",
    "ZenohSession",
    "blocking_publisher",
    "undeclare_all",
    "BoundedInbox",
    "feed_queue",
    "DEFAULT_ENDPOINT",
    "SECURE_ENDPOINT",
    "LivelinessEvent",
    "MODES",
    "QueryReply",
    "Received",
    "Request",
    "SessionError",
    "Stamped",
    "add_zenoh_arguments",
    "config_from_flags",
    "describe",
    "listen_endpoints",
    "open_bridge",
    "open_session",
    "request",
    "zenoh_config",
]
