"""Entry-point registry: segmenters, fusers and readers are found by name, built-ins included."""
from __future__ import annotations

import importlib.util
import sys
from importlib.metadata import entry_points
from pathlib import Path
from typing import Any

import yaml

from dtsbench.errors import PluginError

GROUPS = {"datasets": "dtsbench.datasets", "segmenters": "dtsbench.segmenters", "fusers": "dtsbench.fusers"}


def available(kind: str) -> dict[str, Any]:
    """name -> EntryPoint of every installed plugin of a kind ("datasets", "segmenters", "fusers")."""
    return {ep.name: ep for ep in entry_points(group=GROUPS[kind])}


def _load_from_file(spec: str, kind: str) -> type:
    path_text, _, attr = spec.rpartition(":")
    path = Path(path_text)
    if not path.is_file():
        raise PluginError(f"{path}: {kind[:-1]} plugin file not found")
    mod_name = f"dtsbench_user_plugin_{abs(hash(str(path.resolve())))}"
    module_spec = importlib.util.spec_from_file_location(mod_name, path)
    if module_spec is None or module_spec.loader is None:
        raise PluginError(f"{path}: cannot be imported as a Python module")
    module = importlib.util.module_from_spec(module_spec)
    sys.modules[mod_name] = module
    try:
        module_spec.loader.exec_module(module)
    except (Exception, SystemExit) as exc:  # a plugin's own import error (or exit), shown as one line
        what = f"SystemExit({exc.code!r})" if isinstance(exc, SystemExit) else f"{type(exc).__name__}: {exc}"
        raise PluginError(f"{path}: importing the plugin failed: {what}") from exc
    try:
        return getattr(module, attr)
    except AttributeError:
        raise PluginError(f"{path}: has no attribute {attr!r}") from None


def load(kind: str, name: str) -> type:
    """The class registered as ``name`` in a group, or ``path/to/file.py:ClassName``."""
    if name.endswith(".py") or (":" in name and name.rpartition(":")[0].endswith(".py")):
        if ":" not in name:
            raise PluginError(f"{name}: give the class too, as {name}:ClassName")
        return _load_from_file(name, kind)
    eps = available(kind)
    if name not in eps:
        known = ", ".join(sorted(eps)) or "(none installed)"
        raise PluginError(f"unknown {kind[:-1]} {name!r}; installed: {known}")
    try:
        return eps[name].load()
    except Exception as exc:
        raise PluginError(f"{kind[:-1]} {name!r} ({eps[name].value}) failed to load: "
                          f"{type(exc).__name__}: {exc}") from exc


def parse_value(text: str) -> Any:
    """An option value as a YAML scalar: 0.3 -> float, 3 -> int, true -> bool, null -> None."""
    try:
        return yaml.safe_load(text) if text != "" else ""
    except yaml.YAMLError:
        return text
