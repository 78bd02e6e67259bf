"""The one compiled part: contactprep.io._fke, the fixed-format KIT-ML CSV parser. optional:
without a C compiler the install still succeeds and read_fke uses pyarrow's parser (same
numbers, the CSV read ~4x slower; `python -c "import contactprep.io._fke"` says which you have)."""
from setuptools import Extension, setup

setup(ext_modules=[Extension("contactprep.io._fke", ["contactprep/io/_fke.c"], optional=True,
                             extra_compile_args=["-O2"])])
