"""Child process of the fuzz tests: puts the payloads it reads on stdin (4-byte little-endian length + 1, then the
bytes) on one key, with congestion control BLOCK, so that none is lost. A zero length is a flush: it answers one
byte on stdout once every earlier put has returned.

A separate process because a put that blocks holds the GIL, and the receiving callback in the same process would
need it to drain the queue: in one process the two wait for each other for ever."""

from __future__ import annotations

import struct
import sys

import zenoh


def main() -> int:
    key, endpoint = sys.argv[1], sys.argv[2]
    cfg = zenoh.Config()
    cfg.insert_json5("mode", '"peer"')
    cfg.insert_json5("connect/endpoints", f'["{endpoint}"]')
    cfg.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
    cfg.insert_json5("scouting/multicast/enabled", "false")
    source = sys.argv[3].encode() if len(sys.argv) > 3 else None   # the attachment: "<service>/<id>"
    with zenoh.open(cfg) as session:
        pub = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
        inp, out = sys.stdin.buffer, sys.stdout.buffer
        while True:
            head = inp.read(4)
            if len(head) < 4:
                return 0
            (n,) = struct.unpack("<I", head)
            if n == 0:
                out.write(b"k")
                out.flush()
                continue
            pub.put(inp.read(n - 1), attachment=source)


if __name__ == "__main__":
    raise SystemExit(main())
