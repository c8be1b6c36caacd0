"""What every command line of the package shares: the one-line argument parser and JSON-safe output."""

from __future__ import annotations

import argparse
import math
import re
from typing import NoReturn

import numpy as np

# A value that float() reads and that starts with '-' ("-1e3", "-2.5E-3", "-inf", "-nan"). argparse
# itself takes only "-5" and "-.5" for negative numbers and treats "-1e3" as an unknown option
# ("--rate: expected one argument"), which hides what is wrong with the value.
_NEGATIVE_NUMBER = re.compile(r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$|^-(inf|infinity|nan)$", re.IGNORECASE)


class OneLineArgumentParser(argparse.ArgumentParser):
    """argparse that reports a bad command line as one line ``PROG: error: MESSAGE`` on stderr and
    exits with status 2 (no usage dump), and reads every negative number as a value."""

    def __init__(self, *args: object, **kwargs: object) -> None:
        super().__init__(*args, **kwargs)  # type: ignore[arg-type]
        self._negative_number_matcher = _NEGATIVE_NUMBER

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message}\n")


def exit_code(main: object, argv: list[str]) -> int:
    """``main(argv)`` as its exit status, whether it returns one or exits (argparse) with it."""
    try:
        return int(main(argv) or 0)  # type: ignore[operator]
    except SystemExit as exc:
        return exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)


def json_safe(obj: object) -> object:
    """JSON-safe copy: numpy scalars and arrays to Python, non-finite floats to None (never NaN)."""
    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return json_safe(obj.tolist())
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else None
    return obj
