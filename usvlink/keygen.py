"""`usvlink keygen FILE`: write a new MAVLink 2 signing key.

32 random bytes (``secrets``) as 64 hex digits and a newline, the form
``mavlink.signing_key_file`` and ``emulator.signing_key_file`` read
(usvlink.mavlink.wire.read_signing_key). The file is created owner-only (0600)
and never overwritten (``--force`` replaces it): a key lost by accident locks
the service out of every boat that has it.
"""
from __future__ import annotations

import os
import secrets
import sys


def main(args) -> int:
    path = args.file
    flags = os.O_WRONLY | os.O_CREAT | (os.O_TRUNC if args.force else os.O_EXCL)
    try:
        fd = os.open(path, flags, 0o600)
    except FileExistsError:
        print(f"usvlink keygen: {path} exists (--force replaces it)", file=sys.stderr)
        return 2
    except OSError as e:
        print(f"usvlink keygen: cannot write {path}: {e.strerror}", file=sys.stderr)
        return 2
    with os.fdopen(fd, "w") as f:
        os.fchmod(f.fileno(), 0o600)
        f.write(secrets.token_hex(32) + "\n")
    print(f"usvlink keygen: wrote a 32-byte signing key to {path}; give the same key to the autopilots "
          f"(SETUP_SIGNING, e.g. MAVProxy's `signing setup`) and set mavlink.signing_key_file", file=sys.stderr)
    return 0
