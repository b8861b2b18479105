"""Small expedited SDO client (commissioning and diagnosis; never used inside the cyclic path).

Thin I/O over two callables so it works both before and while the cycle thread owns the socket:
``send(msg)`` queues a frame, ``responses[node]`` is a queue the receiver fills with 0x580 + node.
One transfer at a time (a lock): the control thread and the fault diagnosis thread
(:mod:`drivers.cycle.diagnosis`) share the client, and a drive's SDO server answers one request at a
time on one COB-ID pair.
"""
from __future__ import annotations

import queue
import threading
from collections.abc import Callable, Mapping

import can

from ..errors import DriveError, DriveTimeout, SdoAbort
from . import codec


class SdoClient:
    def __init__(self, send: Callable[[can.Message], None],
                 responses: Mapping[int, queue.Queue[bytes]], timeout_s: float) -> None:
        self._send = send
        self._responses = responses
        self.timeout_s = timeout_s
        self._lock = threading.Lock()

    def _transfer(self, node_id: int, request: bytes, index: int, sub: int,
                  timeout_s: float | None) -> codec.SdoFrame:
        """One request/answer; waits at most ``timeout_s`` [s] (default ``self.timeout_s``) for
        another transfer to end and as long again for the answer."""
        timeout = self.timeout_s if timeout_s is None else timeout_s
        if not self._lock.acquire(timeout=timeout):
            raise DriveTimeout(f"node {node_id}: SDO 0x{index:04X}:{sub:02X} not sent, another "
                               f"transfer still running after {timeout} s", node_id=node_id,
                               observed="sdo busy")
        try:
            return self._exchange(node_id, request, index, sub, timeout)
        finally:
            self._lock.release()

    def _exchange(self, node_id: int, request: bytes, index: int, sub: int,
                  timeout: float) -> codec.SdoFrame:
        q = self._responses[node_id]
        while True:  # drop stale answers
            try:
                q.get_nowait()
            except queue.Empty:
                break
        self._send(can.Message(arbitration_id=codec.SDO_RX_BASE + node_id, data=request,
                               is_extended_id=False))
        try:
            data = q.get(timeout=timeout)
        except queue.Empty:
            raise DriveTimeout(f"node {node_id}: no SDO answer for 0x{index:04X}:{sub:02X} "
                               f"within {timeout} s", node_id=node_id,
                               observed="no response") from None
        resp = codec.decode_sdo_response(data)
        if resp.kind == "abort":
            code = resp.abort_code or 0
            raise SdoAbort(node_id, index, sub, code, codec.SDO_ABORTS.get(code, "unknown"))
        if (resp.index, resp.subindex) != (index, sub):
            raise DriveError(f"node {node_id}: SDO answer for 0x{resp.index:04X}:{resp.subindex:02X}"
                             f", expected 0x{index:04X}:{sub:02X}")
        return resp

    def download(self, node_id: int, index: int, sub: int, value: int, type_: str, *,
                 timeout_s: float | None = None) -> None:
        resp = self._transfer(node_id, codec.encode_sdo_download(
            index, sub, codec.pack_value(value, type_)), index, sub, timeout_s)
        if resp.kind != "download-ok":
            raise DriveError(f"node {node_id}: unexpected SDO answer {resp.kind}")

    def upload(self, node_id: int, index: int, sub: int, type_: str, *,
               timeout_s: float | None = None) -> int:
        resp = self._transfer(node_id, codec.encode_sdo_upload_request(index, sub), index, sub,
                              timeout_s)
        if resp.kind != "upload-ok":
            raise DriveError(f"node {node_id}: unexpected SDO answer {resp.kind}")
        return codec.unpack_value(resp.data, type_)
