from setuptools import setup

setup(cffi_modules=["madrl_fast/_build.py:ffibuilder"])
