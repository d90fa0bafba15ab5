"""Samplers over the host protocol: flow algebra, vanilla / staircase / gated, RTC / async vanilla."""

from sjax.schedules import flow
from sjax.schedules.samplers import (REFRESH_PARTS, SCHEDULES, Schedule, StaircaseCarry, VanillaCarry,
                                     chunk_noise, example_keys, make_schedule, run_chunk,
                                     threshold_from_deltas, vanilla_steps)
from sjax.schedules.rtc import RTC_SCHEDULES, RTCCarry, make_rtc_schedule

__all__ = ["REFRESH_PARTS", "RTC_SCHEDULES", "RTCCarry", "SCHEDULES", "Schedule", "StaircaseCarry", "VanillaCarry", "chunk_noise",
           "example_keys", "flow", "make_rtc_schedule", "make_schedule", "run_chunk", "threshold_from_deltas",
           "vanilla_steps"]
