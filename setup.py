"""The one compiled part: contactprep.io._fke, the fixed-format KIT-ML CSV parser. optional:
without a C compiler the install still succeeds and read_fke uses pyarrow's parser (same
numbers, the CSV read ~4x slower, benchmarks/kitml_parse.py; `python -c "import contactprep.io._fke"` says which you have).

An editable install (``pip install -e .``) also compiles the package's bytecode in place, as
pip does for a regular install: where PYTHONDONTWRITEBYTECODE is set, every command would
otherwise compile its modules from source at start-up (~0.1 s for ``contactprep label``).
A stale .pyc is harmless: Python compares it with the source and recompiles.
"""
import compileall
from pathlib import Path

from setuptools import Extension, setup
from setuptools.command.build_ext import build_ext


class _BuildExt(build_ext):
    def run(self):
        super().run()
        if self.inplace:  # the editable install: the package is run from this tree
            compileall.compile_dir(str(Path(__file__).parent / "contactprep"), quiet=1)


setup(ext_modules=[Extension("contactprep.io._fke", ["contactprep/io/_fke.c"], optional=True,
                             extra_compile_args=["-O2"])],
      cmdclass={"build_ext": _BuildExt})
