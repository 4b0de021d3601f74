"""Content digest of safetensors files: every tensor's name, dtype, shape and bytes, in name
order, and the metadata entries sorted by key (safetensors writes metadata in hash-map order,
so two files with the same content can differ byte for byte).

    python scripts/python/tensor_digest.py FILE...      (prints "<sha256>  FILE" per file)
"""
import hashlib
import json
import struct
import sys


def digest(path):
    with open(path, "rb") as f:
        data = f.read()
    (n,) = struct.unpack("<Q", data[:8])
    header = json.loads(data[8 : 8 + n])
    body = data[8 + n :]
    h = hashlib.sha256()
    meta = header.pop("__metadata__", {}) or {}
    h.update(json.dumps(sorted(meta.items())).encode())
    for name in sorted(header):
        info = header[name]
        start, end = info["data_offsets"]
        h.update(json.dumps([name, info["dtype"], info["shape"]]).encode())
        h.update(body[start:end])
    return h.hexdigest()


if __name__ == "__main__":
    for p in sys.argv[1:]:
        print(f"{digest(p)}  {p}")
