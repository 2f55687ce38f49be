"""Jang's (1993) benchmark problems with his data recipes."""

from .jang import apes, example1_sinc, example2_function

__all__ = ["example1_sinc", "example2_function", "apes"]
