"""Samplers over the host protocol: flow algebra, vanilla / staircase / gated schedules."""

from sjax.schedules import flow

__all__ = ["flow"]
