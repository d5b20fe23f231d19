"""Exception raised by every numerical check of the offline design."""

from __future__ import annotations


class DesignCheckError(ValueError):
    """A design check failed; the message names the quantity, its value and the bound it broke."""
