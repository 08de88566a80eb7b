"""Shared compiled worlds (compiling a layout takes seconds, so they are session fixtures)."""
from __future__ import annotations

import pytest
from simtest_helpers import square_room

from sim.bank import World


@pytest.fixture(scope="session")
def room_world() -> World:
    """The empty 8 m x 8 m square room."""
    return World.build(square_room())


@pytest.fixture(scope="session")
def cafe_world() -> World:
    return World.named("cafe", 0)


@pytest.fixture(scope="session")
def maze_world() -> World:
    return World.named("maze", 0)
