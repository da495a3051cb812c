"""Exceptions that the command line reports as user errors (exit code 2)."""

from __future__ import annotations


class NavTuneError(Exception):
    """A problem with the user's input or options: reported in one line, exit code 2."""


class FormatError(NavTuneError):
    """Input bytes or records that do not follow their format."""


class UnknownFormatError(NavTuneError):
    """An input whose format could not be recognised."""


class ConfigError(NavTuneError):
    """A configuration file or vehicle fact that cannot configure the filter (names the key)."""
