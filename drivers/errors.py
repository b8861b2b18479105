"""The drive layer's single error tree.

Every exception raised on purpose by :mod:`drivers` derives from :class:`DriveError` and, where
it fits, from the matching builtin so callers can catch either (``TimeoutError``, ``ValueError``).
The service maps these to HTTP in one place.
"""
from __future__ import annotations

from dataclasses import dataclass


class DriveError(Exception):
    """Base class of all drive-layer errors."""


class DriveTimeout(DriveError, TimeoutError):
    """A step did not complete in time; ``observed`` names what the bus showed (e.g. statusword)."""

    def __init__(self, message: str, *, node_id: int | None = None, observed: str | None = None) -> None:
        super().__init__(message)
        self.node_id = node_id
        self.observed = observed


@dataclass(frozen=True)
class FaultInfo:
    """Decoded fault of one drive.

    ``emcy_code`` / ``error_register`` / ``vendor`` come from the last EMCY frame (0x80 + node),
    ``error_code_603f`` from object 0x603F when it was read, ``source`` says who detected it
    ("emcy", "statusword", "tpdo-timeout", "heartbeat-timeout", "following-error", "host").
    """

    node_id: int
    source: str
    emcy_code: int | None = None
    error_register: int | None = None
    register_bits: tuple[str, ...] = ()
    vendor: bytes = b""
    error_code_603f: int | None = None
    statusword: int | None = None
    text: str = ""

    def describe(self) -> str:
        parts = [f"node {self.node_id}: {self.source}"]
        if self.emcy_code is not None:
            parts.append(f"EMCY 0x{self.emcy_code:04X} ({self.text or 'unknown'})")
        if self.error_register is not None:
            parts.append(f"register 0x{self.error_register:02X} {list(self.register_bits)}")
        if self.vendor:
            parts.append(f"vendor {self.vendor.hex()}")
        if self.error_code_603f is not None:
            parts.append(f"0x603F=0x{self.error_code_603f:04X}")
        if self.statusword is not None:
            parts.append(f"statusword 0x{self.statusword:04X}")
        if self.source not in ("emcy",) and self.text and self.emcy_code is None:
            parts.append(self.text)
        return ", ".join(parts)


class DriveFault(DriveError):
    """A drive is in Fault (or reported an EMCY); ``fault`` carries the decoded information."""

    def __init__(self, fault: FaultInfo, message: str | None = None) -> None:
        super().__init__(message or fault.describe())
        self.fault = fault


class ConfigError(DriveError, ValueError):
    """Configuration refused; ``key`` is the exact config key (e.g. ``axes[2].node_id``)."""

    def __init__(self, key: str, message: str) -> None:
        super().__init__(f"{key}: {message}")
        self.key = key


class BusError(DriveError):
    """The CAN bus failed: persistent ENOBUFS, error-passive, bus-off, or a send error."""


class MotionProcessDied(BusError):
    """The motion process is gone (killed or crashed): no bus, no drives until reopened."""


class StreamRefused(DriveError, ValueError):
    """A target stream was refused before any frame was sent; ``axis``/``index`` locate the cause."""

    def __init__(self, message: str, *, axis: str | None = None, index: int | None = None) -> None:
        super().__init__(message)
        self.axis = axis
        self.index = index


class SdoAbort(DriveError):
    """The drive answered an SDO request with an abort code."""

    def __init__(self, node_id: int, index: int, subindex: int, code: int, meaning: str) -> None:
        super().__init__(
            f"node {node_id}: SDO 0x{index:04X}:{subindex:02X} aborted 0x{code:08X} ({meaning})"
        )
        self.node_id = node_id
        self.index = index
        self.subindex = subindex
        self.code = code


class CommissioningError(DriveError):
    """A read-back did not match what was written, or a drive is not in the expected mode."""
