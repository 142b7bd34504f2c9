"""The compiled part: one C extension on the recorder's per-message path.

``teleop_aog.recorder._chunk``: the MCAP chunk in progress (recorder.chunk_writer).

Everything else is in pyproject.toml. It is optional: without a C compiler the install still
succeeds and the recorder runs the pure-Python equivalent, which writes the same files a little
slower a message (docs/benchmarks.md; ``python -c "import teleop_aog.recorder._chunk"`` says
which you have).
"""

from setuptools import Extension, setup

setup(ext_modules=[Extension("teleop_aog.recorder._chunk", ["recorder/_chunk.c"], optional=True)])
