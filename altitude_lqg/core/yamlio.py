"""Reading the package's YAML files (plant, gains) with one-line errors."""

from __future__ import annotations

from pathlib import Path

import yaml

from altitude_lqg.core.errors import UserError


def read_yaml(path: str | Path, what: str) -> object:
    """The parsed content of ``path``; UserError naming ``what`` (e.g. 'plant file') on any failure."""
    path = Path(path)
    try:
        return yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise UserError(f"{what} not found: {path}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise UserError(f"cannot read {what} {path}: {exc}") from None
    except yaml.YAMLError as exc:
        raise UserError(f"{what} {path} is not valid YAML: {str(exc).splitlines()[0]}") from None
