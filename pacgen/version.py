"""The package version, in one place (the generated problem.json records it)."""

__version__ = "0.1.0"
