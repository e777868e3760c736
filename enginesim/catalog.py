"""Bundled engines and `load_engine(name_or_path)`."""
from __future__ import annotations

from importlib import resources
from pathlib import Path

from .spec import EngineFileError, EngineSpec, parse_engine


def _bundled() -> dict[str, resources.abc.Traversable]:
    root = resources.files("enginesim.engines")
    return {p.name[:-5]: p for p in root.iterdir() if p.name.endswith(".toml")}


def list_engines() -> list[str]:
    """Names of the bundled engines, sorted."""
    return sorted(_bundled())


def load_engine(name_or_path: str | Path) -> EngineSpec:
    """A bundled engine by name (see `list_engines()`), or an engine TOML file by path."""
    bundled = _bundled()
    key = str(name_or_path)
    if key in bundled:
        return parse_engine(bundled[key].read_text(), source=f"{key}.toml")
    path = Path(name_or_path)
    if not path.is_file():
        raise EngineFileError(
            f"{key}: no such engine file and not a bundled engine ({', '.join(sorted(bundled))})")
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise EngineFileError(f"{path}: cannot read: {e}") from None
    return parse_engine(text, source=str(path))
