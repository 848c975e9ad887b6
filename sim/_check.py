"""Validation helpers of :mod:`sim`: the project's one set, :mod:`imujoint.checks`."""

from __future__ import annotations

from imujoint.checks import check_choice, check_range, check_type, is_integer, is_real

__all__ = ["check_range", "check_choice", "check_type", "is_real", "is_integer"]
