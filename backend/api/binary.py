"""Arrays for the UI as raw little-endian bytes: shape and dtype in headers, an ETag of
the content so browsers revalidate cheaply (304 when unchanged)."""

from __future__ import annotations

import hashlib

import numpy as np
from fastapi import Request, Response

SHAPE_HEADER = "X-Array-Shape"
DTYPE_HEADER = "X-Array-Dtype"

BINARY_RESPONSE = {200: {"description": "raw little-endian array bytes; shape in X-Array-Shape "
                                        "(comma-separated), dtype in X-Array-Dtype (e.g. float32)",
                         "content": {"application/octet-stream": {}}},
                   304: {"description": "not modified (If-None-Match matched the ETag)"}}


def array_response(request: Request, a: np.ndarray, dtype="float32") -> Response:
    a = np.ascontiguousarray(a, dtype=np.dtype(dtype).newbyteorder("<"))
    body = a.tobytes()
    etag = '"' + hashlib.blake2b(body + str(a.shape).encode(), digest_size=16).hexdigest() + '"'
    headers = {"ETag": etag, "Cache-Control": "private, no-cache", SHAPE_HEADER: ",".join(map(str, a.shape)),
               DTYPE_HEADER: np.dtype(dtype).name,
               "Access-Control-Expose-Headers": f"ETag, {SHAPE_HEADER}, {DTYPE_HEADER}"}
    if etag in [t.strip() for t in request.headers.get("if-none-match", "").split(",")]:
        return Response(status_code=304, headers=headers)
    return Response(body, media_type="application/octet-stream", headers=headers)
