"""Find, load and override presets.

``load_preset("piper_o6")`` loads a shipped preset; a path to a YAML file works too.
Overrides (``--set arm.bus.channel=can1``) are applied to the YAML document before the
strict validation, so they are checked exactly like the file.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import yaml

from teledex.hardware.errors import PresetError
from teledex.presets.schema import Preset, parse_preset, to_plain


@dataclass(frozen=True)
class LoadedPreset:
    """A validated preset with where it came from and the overrides applied."""

    preset: Preset
    source: str
    overrides: tuple[str, ...]

    def resolved(self) -> dict[str, Any]:
        """The fully resolved preset as plain data (what goes into metadata.json)."""
        return to_plain(self.preset)


def shipped_presets() -> list[str]:
    d = resources.files("teledex.presets")
    return sorted(p.name[:-5] for p in d.iterdir() if p.name.endswith(".yaml"))


def _locate(name_or_path: str) -> Path:
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml") or p.exists():
        if not p.is_file():
            raise PresetError(str(p), "", "no such preset file")
        return p
    shipped = Path(str(resources.files("teledex.presets").joinpath(f"{name_or_path}.yaml")))
    if not shipped.is_file():
        raise PresetError(name_or_path, "", "no shipped preset of that name and no such file", shipped_presets())
    return shipped


def _apply_override(doc: dict[str, Any], spec: str, file: str) -> None:
    if "=" not in spec:
        raise PresetError(file, spec, "an override must look like dotted.field=value")
    key, raw = spec.split("=", 1)
    key = key.strip()
    parts = key.split(".")
    if not key or any(not p for p in parts):
        raise PresetError(file, key, "an override needs a dotted field path")
    try:
        value = yaml.safe_load(raw) if raw.strip() else ""
    except yaml.YAMLError as exc:
        raise PresetError(file, key, f"value {raw!r} is not valid YAML: {exc}") from None
    node: Any = doc
    for i, p in enumerate(parts[:-1]):
        if not isinstance(node, dict):
            raise PresetError(file, ".".join(parts[: i + 1]), "is not a mapping, cannot set a field below it")
        if p not in node or node[p] is None:
            node[p] = {}
        node = node[p]
    if not isinstance(node, dict):
        raise PresetError(file, ".".join(parts[:-1]), "is not a mapping, cannot set a field below it")
    node[parts[-1]] = value


def load_preset(name_or_path: str, overrides: tuple[str, ...] | list[str] = ()) -> LoadedPreset:
    """Load and strictly validate a preset; raise PresetError naming file and dotted field."""
    path = _locate(name_or_path)
    file = str(path)
    try:
        doc = yaml.safe_load(path.read_text(encoding="utf-8"))
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}" if mark is not None else ""
        raise PresetError(file, where, f"not valid YAML: {getattr(exc, 'problem', exc)}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise PresetError(file, "", f"cannot read: {exc}") from None
    if not isinstance(doc, dict):
        raise PresetError(file, "", "a preset must be a YAML mapping")
    doc = copy.deepcopy(doc)
    label = file
    if overrides:
        for spec in overrides:
            _apply_override(doc, spec, file + " (--set)")
        label = f"{file} (with --set {', '.join(overrides)})"
    preset = parse_preset(doc, label)
    from teledex.hardware.registry import check_preset_against_hardware

    check_preset_against_hardware(preset, label)
    return LoadedPreset(preset=preset, source=file, overrides=tuple(overrides))


def preset_yaml(loaded: LoadedPreset) -> str:
    return yaml.safe_dump(loaded.resolved(), sort_keys=False)
