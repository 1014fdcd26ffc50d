"""The project's exception tree.

Every error the companion raises on purpose derives from :class:`RotorHealthError`,
so the CLI and the service can tell "we said no, and why" from a bug.

    RotorHealthError
    ├── ConfigError          bad config file or flag values (exit 2)
    ├── LinkError            MAVLink connection could not be opened or was lost
    │   └── SigningError     signing key unreadable or malformed
    ├── VehicleError         the vehicle refused or did not answer a command
    ├── DiagnosisError       the diagnosis core was handed unusable input
    ├── BaselineError        a stored baseline is missing, unreadable or incompatible
    └── StateStoreError      the SQLite history could not be opened or written
"""

__all__ = [
    "BaselineError",
    "ConfigError",
    "DiagnosisError",
    "LinkError",
    "RotorHealthError",
    "SigningError",
    "StateStoreError",
    "VehicleError",
]


class RotorHealthError(Exception):
    """Base of every deliberate error of the companion."""


class ConfigError(RotorHealthError):
    """A configuration file or command-line value is invalid."""


class LinkError(RotorHealthError):
    """A MAVLink link could not be opened, or broke."""


class SigningError(LinkError):
    """A MAVLink 2 signing key could not be read or is malformed.

    The key file format is the protocol's (:mod:`rotorlink.signing`, shared with the
    emulator); ``companion.adapters.mavlink.signing`` re-raises its ``SigningKeyError`` as this.
    """


class VehicleError(RotorHealthError):
    """The vehicle refused a command or did not acknowledge it in time."""


class DiagnosisError(RotorHealthError):
    """The diagnosis core was given input it cannot use (programming error at a boundary)."""


class BaselineError(RotorHealthError):
    """A baseline is missing, unreadable, or made for another vehicle layout."""


class StateStoreError(RotorHealthError):
    """The history / baseline store could not be opened or written."""
