"""Typed errors raised by helixopt.

Every error subclasses a built-in (``ValueError``, ``TypeError`` or ``RuntimeError``) so that
callers who do not know helixopt can still catch it, in the manner of ``control.exception``.
Messages name the argument or limit at fault, the numbers involved, and what to try next.
"""

from __future__ import annotations

__all__ = [
    "HelixoptError",
    "ConfigError",
    "ExcitationError",
    "SolverError",
    "InfeasibleError",
    "OutOfReachError",
    "UnboundedError",
    "InaccurateSolutionError",
    "NotDPPError",
    "TimebaseError",
    "NotFittedError",
]


class HelixoptError(Exception):
    """Base class of every error raised on purpose by helixopt."""


class ConfigError(HelixoptError, ValueError):
    """A problem card, keyword argument or input value is invalid.

    The message names the offending argument (or card key) and how to fix it.
    """


class ExcitationError(ConfigError):
    """The data are not persistently exciting: they cannot determine the parameters asked for.

    Raised, for example, by VRFT when the input is constant or the regressor matrix is
    numerically rank deficient. The message names the test that failed and how to excite the
    plant (a PRBS, noise or a multisine input).
    """


class SolverError(HelixoptError, RuntimeError):
    """A solver failed outright (crashed, hit its iteration limit, or is not installed)."""


class InfeasibleError(HelixoptError, ValueError):
    """The optimisation problem has no feasible point; the message names the binding limits."""


class OutOfReachError(InfeasibleError):
    """A requested field (or other target) lies beyond what the hardware limits allow.

    Attributes
    ----------
    reachable : float or None
        The largest reachable magnitude in the requested direction, in SI units.
    requested : float or None
        The requested magnitude, in SI units.
    """

    def __init__(
        self, message: str, *, reachable: float | None = None, requested: float | None = None
    ) -> None:
        super().__init__(message)
        self.reachable = reachable
        self.requested = requested


class UnboundedError(HelixoptError, ValueError):
    """The optimisation problem is unbounded: a constraint or regulariser is missing."""


class InaccurateSolutionError(HelixoptError, RuntimeError):
    """The solver stopped at an inaccurate solution (status ``*_inaccurate``)."""


class NotDPPError(HelixoptError, TypeError):
    """A parametrised problem is not DPP, so re-solves would recompile from scratch."""


class TimebaseError(HelixoptError, ValueError):
    """Signals or systems with different sampling times were combined."""


class NotFittedError(HelixoptError, AttributeError):
    """A model was used before it was fitted or tuned."""
