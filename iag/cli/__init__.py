"""Thin command-line wrappers: parse arguments, call the library, print errors."""
