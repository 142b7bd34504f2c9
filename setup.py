"""The one compiled part: the recorder's fast-path grammar matcher (recorder/_grammar.c).

Everything else is in pyproject.toml. The extension is optional: without a C compiler the
install still succeeds and recorder.schemas matches with its regular expressions alone
(about 1 us a message slower; ``python -c "import recorder._grammar"`` says which you have).
"""

from setuptools import Extension, setup

setup(ext_modules=[Extension("recorder._grammar", ["recorder/_grammar.c"], optional=True)])
