"""Shared test configuration. Zenoh and fixture-stream fixtures come from the project's own
pytest plugin (``recorder.pytest_plugin``, registered through the ``pytest11`` entry point)."""

import pytest


@pytest.fixture(scope="module")
def robot():
    """Baxter loaded into a real pybullet DIRECT client of the test module's own."""
    import pybullet as p

    from teleop_aog.robot import baxter

    client = p.connect(p.DIRECT)
    try:
        yield baxter.load(client)
    finally:
        p.disconnect(physicsClientId=client)
