"""The compiled parts: two C extensions on the recorder's per-message path.

- ``recorder._grammar``: the fast-path grammar matcher (recorder.schemas);
- ``recorder._chunk``: the MCAP chunk in progress (recorder.chunk_writer).

Everything else is in pyproject.toml. Both are optional: without a C compiler the install still
succeeds and the recorder runs their pure-Python equivalents, which write the same files about
2 us a message slower (``python -c "import recorder._grammar, recorder._chunk"`` says which you
have).
"""

from setuptools import Extension, setup

setup(ext_modules=[
    Extension("recorder._grammar", ["recorder/_grammar.c"], optional=True),
    Extension("recorder._chunk", ["recorder/_chunk.c"], optional=True),
])
