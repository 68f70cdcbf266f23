"""What the command-line entry points share: bad input ends in one ``error:`` line, not a traceback."""

from __future__ import annotations

import argparse
import math
import os
import sys
from collections.abc import Callable, Mapping
from typing import NoReturn


def run(main: Callable[[], int], exit_codes: Mapping[type[Exception], int] | None = None) -> NoReturn:
    """Exit with ``main()``'s code; the listed errors (bad values, missing files) print one line instead.

    Args:
        main: The command; returns its exit code.
        exit_codes: Extra exception types and their exit codes, beside ValueError and FileNotFoundError (2).
    """
    codes: dict[type[Exception], int] = {ValueError: 2, FileNotFoundError: 2, **(exit_codes or {})}
    try:
        sys.exit(main())
    except tuple(codes) as error:
        print(f"error: {error}", file=sys.stderr)
        sys.exit(next(code for kind, code in codes.items() if isinstance(error, kind)))
    except KeyboardInterrupt:
        print("\ninterrupted", file=sys.stderr)
        sys.exit(130)


def first_line(error: BaseException) -> str:
    """The first line of an error's message (its type's name if it has none), for one-line reports."""
    text = str(error).strip()
    return text.splitlines()[0] if text else type(error).__name__


class ArgumentParser(argparse.ArgumentParser):
    """argparse's parser whose errors are a ``ValueError`` (one ``error:`` line through :func:`run`).

    argparse itself prints the whole usage block before its message; the message alone names the bad
    argument and value, and ``--help`` has the rest.
    """

    def error(self, message: str) -> NoReturn:
        raise ValueError(f"{message} (see {self.prog} --help)")


def check_positive(name: str, value: int | None) -> None:
    """Refuse a count below 1 (``None`` means "not given" and passes)."""
    if value is not None and value < 1:
        raise ValueError(f"{name} must be at least 1, got {value}")


def check_finite_non_negative(name: str, value: float | None, at_most: float = math.inf) -> None:
    """Refuse a weight that is negative, NaN, infinite or above ``at_most`` (``None`` means "not given"
    and passes)."""
    if value is not None and not (math.isfinite(value) and value >= 0.0):
        raise ValueError(f"{name} must be a finite number ≥ 0, got {value}")
    if value is not None and value > at_most:
        raise ValueError(f"{name} {value:g} is above {at_most:g}, where it would drown PPO's own loss")


def check_folder_path(name: str, path: str | None) -> None:
    """Refuse a folder argument that names an existing file (``None`` or an empty string: not given)."""
    if path == "":
        raise ValueError(f"{name} is empty; give a folder")
    if path and os.path.exists(path) and not os.path.isdir(path):
        raise ValueError(f"{name} {path} is a file; give a folder (new or existing)")


DEVICE_FORMS = "auto, cpu, cuda, cuda:N"
"""What a ``--device`` may say; whether this machine has it is checked once torch is imported."""


def check_device_name(name: str, device: str | None) -> None:
    """Refuse a device string no machine has (``tpu``, ``cuda:x``) before the slow imports."""
    if device is None or device in ("auto", "cpu", "cuda"):
        return
    index = device.removeprefix("cuda:")
    if device.startswith("cuda:") and index.isdigit():
        return
    raise ValueError(f"unknown {name} {device!r}; choose one of: {DEVICE_FORMS}")
