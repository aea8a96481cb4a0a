"""Shipped presets (``*.yaml`` package data), their schema and the strict loader."""

from teledex.presets.loader import LoadedPreset, load_preset, preset_yaml, shipped_presets
from teledex.presets.schema import Preset

__all__ = ["LoadedPreset", "Preset", "load_preset", "preset_yaml", "shipped_presets"]
