"""One error tree for craneassist: every error a user can trigger is a ``CraneAssistError``.

All of them subclass ``ValueError`` too, so ``except ValueError`` catches any of them: bad
input raises a ``ValueError`` subclass whose message says what was wrong.
"""

from __future__ import annotations


class CraneAssistError(ValueError):
    """Root of every craneassist error."""


class InvalidInput(CraneAssistError):
    """An argument has the wrong shape, a non-finite value or an impossible value."""


class NotWithinConfigurationLimits(CraneAssistError):
    """A joint position lies outside its limits by more than the accepted tolerance."""

    def __init__(self, joint: str, value: float, lower: float, upper: float, tolerance: float):
        self.joint = joint
        self.value = value
        self.lower = lower
        self.upper = upper
        self.tolerance = tolerance
        super().__init__(
            f"joint {joint!r} at {value:.6g} is outside its limits [{lower:.6g}, {upper:.6g}] "
            f"by more than the tolerance {tolerance:.3g}"
        )


class UnknownName(CraneAssistError):
    """A name (solver, policy, environment, ...) is not known; the message lists the known ones."""

    def __init__(self, kind: str, name: str, known: list[str] | tuple[str, ...], hint: str = ""):
        import difflib

        self.kind = kind
        self.name = name
        self.known = tuple(known)
        close = difflib.get_close_matches(name, self.known, n=1)
        msg = f"unknown {kind} {name!r}; known: {', '.join(sorted(self.known)) or '(none)'}"
        if close:
            msg += f". Did you mean {close[0]!r}?"
        if hint:
            msg += f" {hint}"
        super().__init__(msg)


class MissingExtra(CraneAssistError, ImportError):
    """An optional dependency is not installed; the message names the extra that brings it."""

    def __init__(self, module: str, extra: str):
        self.module = module
        self.extra = extra
        super().__init__(
            f"{module!r} is not installed; install the extra: pip install 'craneassist[{extra}]'"
        )


def require(module: str, extra: str):
    """Import ``module`` or raise :class:`MissingExtra` naming ``extra``."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise MissingExtra(module, extra) from exc
