"""TOML files (trial.toml, pipeline files, robot configurations): one reader for all of them."""

from __future__ import annotations

from pathlib import Path

from ..core.errors import InputFileError

try:
    import tomllib
except ModuleNotFoundError:  # Python < 3.11
    import tomli as tomllib


def read_toml(path) -> dict:
    """The TOML document at ``path`` as a dict.

    Raises
    ------
    InputFileError
        When the file is not UTF-8 text or not valid TOML (naming the file and the parser's reason).
    """
    path = Path(path)
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except UnicodeDecodeError:
        raise InputFileError(path, "not a text (UTF-8) TOML file") from None
    except tomllib.TOMLDecodeError as exc:
        raise InputFileError(path, f"not valid TOML: {exc}") from None
