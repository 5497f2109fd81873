"""Whether an S3 server's conditional writes are atomic, as florarch needs them to be.

Fires ROUNDS rounds of WRITERS concurrent PUTs of one new key with `If-None-Match: *` and
counts the rounds in which more than one succeeded (on S3, exactly one does). Exit status 1
if any did. Credentials and region come from the standard AWS variables (default: moto's
any-key). The keys it writes, under `florarch-put-race/<run>/`, are deleted at the end.

    python put_race.py ENDPOINT BUCKET [--rounds 1000] [--writers 4] [--create-bucket]
"""

import argparse
import os
import sys
import threading
import uuid

import boto3
import botocore


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("endpoint")
    ap.add_argument("bucket")
    ap.add_argument("--rounds", type=int, default=1000)
    ap.add_argument("--writers", type=int, default=4)
    ap.add_argument("--create-bucket", action="store_true")
    a = ap.parse_args()
    kw = dict(
        endpoint_url=a.endpoint,
        region_name=os.environ.get("AWS_REGION", "us-east-1"),
        aws_access_key_id=os.environ.get("AWS_ACCESS_KEY_ID", "test"),
        aws_secret_access_key=os.environ.get("AWS_SECRET_ACCESS_KEY", "test"),
    )
    if a.create_bucket:
        boto3.client("s3", **kw).create_bucket(Bucket=a.bucket)
    clients = [boto3.client("s3", **kw) for _ in range(a.writers)]
    prefix = f"florarch-put-race/{uuid.uuid4().hex}/"
    doubled = 0
    for r in range(a.rounds):
        won = []
        start = threading.Barrier(a.writers)

        def put(client, i):
            start.wait()
            try:
                client.put_object(
                    Bucket=a.bucket, Key=f"{prefix}{r}", Body=str(i).encode(), IfNoneMatch="*"
                )
                won.append(i)
            except botocore.exceptions.ClientError:
                pass

        threads = [threading.Thread(target=put, args=(c, i)) for i, c in enumerate(clients)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        doubled += len(won) > 1
    s3 = clients[0]
    for page in s3.get_paginator("list_objects_v2").paginate(Bucket=a.bucket, Prefix=prefix):
        for o in page.get("Contents", []):
            s3.delete_object(Bucket=a.bucket, Key=o["Key"])
    print(
        f"{a.endpoint}: in {doubled} of {a.rounds} rounds more than one of {a.writers} "
        f"concurrent put-if-absent of one new key succeeded"
        + ("" if doubled == 0 else ": conditional writes are not atomic there")
    )
    return 1 if doubled else 0


if __name__ == "__main__":
    sys.exit(main())
