"""The compiled parts: two C extensions on the recorder's per-message path.

- ``teleop_aog.recorder._grammar``: the fast-path grammar matcher (recorder.schemas);
- ``teleop_aog.recorder._chunk``: the MCAP chunk in progress (recorder.chunk_writer).

Everything else is in pyproject.toml. Both are optional: without a C compiler the install still
succeeds and the recorder runs their pure-Python equivalents, which write the same files about
2 us a message slower (``python -c "import teleop_aog.recorder._grammar, teleop_aog.recorder._chunk"`` says which you
have).
"""

from setuptools import Extension, setup

setup(ext_modules=[
    Extension("teleop_aog.recorder._grammar", ["recorder/_grammar.c"], optional=True),
    Extension("teleop_aog.recorder._chunk", ["recorder/_chunk.c"], optional=True),
])
