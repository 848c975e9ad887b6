"""Estimators behind one protocol: ``run(rec: Recording) -> Estimate``."""

from .base import Estimator
from .heading_filter import HeadingFilter, HeadingFilterParams

__all__ = ["Estimator", "HeadingFilter", "HeadingFilterParams"]
