"""Fixtures shared by the test modules."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from protocol.zenoh_glue import open_session, zenoh_config
from studio.launcher import free_port


@pytest.fixture
def router_ep() -> Iterator[str]:
    """A router session in this process, on a free loopback port."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    session = open_session(zenoh_config(mode="router", listen=[ep]))
    yield ep
    session.close()
