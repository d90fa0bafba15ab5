"""Helpers shared by the training launchers (experiments.train, experiments.pretrain)."""

from __future__ import annotations

import dataclasses
import logging as py_logging

from absl import app, flags, logging

from sjax import config as config_lib


def check_preset(name: str) -> bool:
  """flags validator: an unknown --preset fails at parse time with a did-you-mean."""
  if name not in config_lib.PRESET_NAMES:
    raise flags.ValidationError(f"unknown --preset={name!r}; choose from {config_lib.PRESET_NAMES}"
                                f"{config_lib.did_you_mean(name, config_lib.PRESET_NAMES)}")
  return True


def parse_overrides(items: list[str]) -> dict:
  """FIELD=VALUE strings -> typed ModelConfig overrides (types from the dataclass defaults)."""
  fields = {f.name for f in dataclasses.fields(config_lib.ModelConfig)}
  out = {}
  for item in items:
    name, sep, value = item.partition("=")
    if not sep or name not in fields:
      raise app.UsageError(f"--override={item!r}: expected FIELD=VALUE with FIELD a ModelConfig "
                           f"field{config_lib.did_you_mean(name, sorted(fields))}")
    default = getattr(config_lib.PRESETS[0], name)
    try:
      out[name] = (value.lower() in ("1", "true") if isinstance(default, bool)
                   else type(default)(value))
    except ValueError:
      raise app.UsageError(f"--override={item!r}: {value!r} is not a {type(default).__name__}") from None
  return out


def checked_overrides(preset: str, items: list[str]) -> dict:
  """parse_overrides, then builds the preset with them so that an inconsistent one (K * G != H,
  an image size the encoder cannot take) fails now, naming --override, not deep in training."""
  overrides = parse_overrides(items)
  try:
    config_lib.get_preset(preset, **overrides)
  except ValueError as err:
    raise app.UsageError(f"--override={','.join(items)}: {err}") from None
  return overrides


def quiet_orbax() -> None:
  """Keeps orbax's per-save INFO chatter out of the progress log (warnings still show)."""
  logging.get_absl_handler().addFilter(
      lambda r: "orbax" not in r.pathname or r.levelno >= py_logging.WARNING)
