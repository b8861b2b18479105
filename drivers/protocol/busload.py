"""Worst-case classic-CAN bus load (11-bit IDs, bit stuffing included). Pure arithmetic.

Frame length = 47 + 8·n bit; stuffing can add at most ⌊(34 + 8·n − 1)/4⌋ bits over the 34 + 8·n
bits from SOF to the end of the CRC (corrected bound, Davis et al. 2007).
"""
from __future__ import annotations

from collections.abc import Iterable


def frame_bits_nominal(dlc: int) -> int:
    if not 0 <= dlc <= 8:
        raise ValueError(f"classic CAN DLC must be 0..8, got {dlc}")
    return 47 + 8 * dlc


def frame_bits_worst(dlc: int) -> int:
    """Worst-case bits on the wire for one 11-bit frame with ``dlc`` data bytes."""
    return frame_bits_nominal(dlc) + (34 + 8 * dlc - 1) // 4


def cycle_bits_worst(dlcs: Iterable[int]) -> int:
    return sum(frame_bits_worst(d) for d in dlcs)


def cyclic_frames(n_drives: int, rpdo_dlc: int = 6, tpdo_dlc: int = 6) -> list[int]:
    """DLCs of one cycle: SYNC + one RPDO and one TPDO per drive."""
    return [0] + [rpdo_dlc] * n_drives + [tpdo_dlc] * n_drives


def load(bits_per_cycle: int, bitrate: int, cycle_s: float) -> float:
    """Fraction of the bus time used (1.0 = 100 %)."""
    return bits_per_cycle / (bitrate * cycle_s)


def heartbeat_load(n_nodes: int, period_s: float, bitrate: int) -> float:
    return n_nodes * frame_bits_worst(1) / (bitrate * period_s)
