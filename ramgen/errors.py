"""Errors shared by the runtime and the generator (one class, one import name)."""
from __future__ import annotations


class DescriptionError(ValueError):
    """A robot or scenario file that cannot be used; the message is one line."""

    def __init__(self, source: str, field_name: str, message: str):
        self.source = source
        self.field = field_name
        super().__init__(f"{source}: {field_name}: {message}")


class UsageError(Exception):
    """A bad command line or option; the message is one line (exit code 2)."""
