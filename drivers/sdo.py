"""Small expedited SDO client (commissioning only; never used inside the cyclic path).

Thin I/O over two callables so it works both before and while the cycle thread owns the socket:
``send(msg)`` queues a frame, ``responses[node]`` is a queue the receiver fills with 0x580 + node.
"""
from __future__ import annotations

import queue
from collections.abc import Callable, Mapping

import can

from . import codec
from .errors import DriveError, DriveTimeout, SdoAbort


class SdoClient:
    def __init__(self, send: Callable[[can.Message], None],
                 responses: Mapping[int, "queue.Queue[bytes]"], timeout_s: float):
        self._send = send
        self._responses = responses
        self.timeout_s = timeout_s

    def _transfer(self, node_id: int, request: bytes, index: int, sub: int) -> codec.SdoFrame:
        q = self._responses[node_id]
        while True:  # drop stale answers
            try:
                q.get_nowait()
            except queue.Empty:
                break
        self._send(can.Message(arbitration_id=codec.SDO_RX_BASE + node_id, data=request,
                               is_extended_id=False))
        try:
            data = q.get(timeout=self.timeout_s)
        except queue.Empty:
            raise DriveTimeout(f"node {node_id}: no SDO answer for 0x{index:04X}:{sub:02X} "
                               f"within {self.timeout_s} s", node_id=node_id,
                               observed="no response") from None
        resp = codec.decode_sdo_response(data)
        if resp.kind == "abort":
            code = resp.abort_code or 0
            raise SdoAbort(node_id, index, sub, code, codec.SDO_ABORTS.get(code, "unknown"))
        if (resp.index, resp.subindex) != (index, sub):
            raise DriveError(f"node {node_id}: SDO answer for 0x{resp.index:04X}:{resp.subindex:02X}"
                             f", expected 0x{index:04X}:{sub:02X}")
        return resp

    def download(self, node_id: int, index: int, sub: int, value: int, type_: str) -> None:
        resp = self._transfer(node_id, codec.encode_sdo_download(
            index, sub, codec.pack_value(value, type_)), index, sub)
        if resp.kind != "download-ok":
            raise DriveError(f"node {node_id}: unexpected SDO answer {resp.kind}")

    def upload(self, node_id: int, index: int, sub: int, type_: str) -> int:
        resp = self._transfer(node_id, codec.encode_sdo_upload_request(index, sub), index, sub)
        if resp.kind != "upload-ok":
            raise DriveError(f"node {node_id}: unexpected SDO answer {resp.kind}")
        return codec.unpack_value(resp.data, type_)
