"""Chunked uploads, reassembled per name: chunk 0 starts afresh (a host that lost a reply uploads again), a chunk
out of order or a file over the size limit discards what came, the last chunk is checked against the SHA-256."""

from __future__ import annotations

import base64
import hashlib
from dataclasses import dataclass, field

from ..core.contract import Upload
from ..core.errors import CommandError
from ..core.protocol import MAX_UPLOAD


@dataclass
class _Partial:
    next: int = 0
    data: bytearray = field(default_factory=bytearray)


class UploadAssembler:
    def __init__(self) -> None:
        self._partial: dict[str, _Partial] = {}

    def add(self, chunk: Upload) -> bytes | int:
        """The whole file once the last chunk came (its SHA-256 checked), else the bytes received so far."""
        name = chunk.name
        if chunk.index == 0:
            self._partial.pop(name, None)
        partial = self._partial.setdefault(name, _Partial())
        if chunk.index != partial.next:
            self._partial.pop(name, None)
            raise CommandError(
                f"upload {name}: chunk {chunk.index} out of order (expected {partial.next}); start again"
            )
        partial.data += base64.b64decode(chunk.data, validate=True)  # checked to be base64
        partial.next += 1
        if len(partial.data) > MAX_UPLOAD:
            self._partial.pop(name, None)
            raise CommandError(f"upload {name}: larger than {MAX_UPLOAD} bytes")
        if not chunk.last:
            return len(partial.data)
        data = bytes(self._partial.pop(name).data)
        if hashlib.sha256(data).hexdigest() != chunk.sha256:
            raise CommandError(f"upload {name}: SHA-256 mismatch; nothing was stored")
        return data
