"""The SITL's error."""

from __future__ import annotations

from missions.errors import AeroResQError


class SitlError(AeroResQError):
    """The SITL could not start or was asked something impossible."""
