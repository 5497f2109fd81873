"""moto's S3 server with conditional writes made atomic, as on S3.

moto 5.2.7 answers `If-None-Match: *` by looking the key up and then storing the object, in
a threaded server: two concurrent PUTs of one new key can both succeed. AWS S3 and MinIO
guarantee that exactly one does, and florarch's claims, Delta commits and log entries rely
on it. The 8-writer bucket test met it (two writers each created claim 113-000000, 20 ms
apart; the second then lost its Delta commit to the first and ran again). This runs
moto_server with each PUT or POST of an object under one lock, so that the check and the
store are one step.

    python moto_atomic.py [moto_server arguments]
"""

import sys
import threading

from moto.s3.responses import S3Response
from moto.server import main

_lock = threading.Lock()


def _atomic(method):
    def locked(self, *args, **kwargs):
        with _lock:
            return method(self, *args, **kwargs)

    return locked


S3Response.put_object = _atomic(S3Response.put_object)
S3Response._key_response_post = _atomic(S3Response._key_response_post)

if __name__ == "__main__":
    main(sys.argv[1:])
