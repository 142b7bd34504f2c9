"""Shared test configuration. Zenoh and fixture-stream fixtures come from the project's own
pytest plugin (``recorder.pytest_plugin``, registered through the ``pytest11`` entry point)."""
