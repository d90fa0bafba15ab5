"""Samplers over the host protocol: flow algebra, vanilla / staircase / gated schedules."""

from sjax.schedules import flow
from sjax.schedules.samplers import (SCHEDULES, Schedule, StaircaseCarry, VanillaCarry,
                                     chunk_noise, example_keys, make_schedule, run_chunk,
                                     threshold_from_deltas)

__all__ = ["SCHEDULES", "Schedule", "StaircaseCarry", "VanillaCarry", "chunk_noise",
           "example_keys", "flow", "make_schedule", "run_chunk", "threshold_from_deltas"]
